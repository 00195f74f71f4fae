"""The methods a grid compares, by name: ``baseline`` or ``ctrlz-<test>[:<label>][@<threshold>]``.

The tests and the default threshold are the supervisor core's own (``ctrlz_ros.core.statistics``,
``ctrlz_ros.core.decision``), so a name means what the supervisor will do.
"""

from dataclasses import dataclass
import re
from typing import Dict, Iterable, List, Optional

from ctrlz_ros.core.config import DEFAULT_THRESHOLD
from ctrlz_ros.core.statistics import TESTS


@dataclass(frozen=True)
class Variant:
    """
    A method of the comparison. Names: ``baseline`` (no evaluations, no supervisor),
    ``ctrlz-<test>`` (``mann_whitney``, ``gaussian`` or ``mean``), ``ctrlz-rolling`` (rolling
    evaluation judged by Mann-Whitney; ``ctrlz-rolling-<test>`` for another test), each with
    an optional ``:<label>`` naming a configuration of its own (the grid's ``per_variant``
    gives its trainer and supervisor parameters, e.g. ``ctrlz-mann_whitney:paper``) and an
    optional ``@<threshold>`` (default 0.1), e.g. ``ctrlz-mann_whitney:paper@0.05``.
    """

    name: str
    supervised: bool
    test: Optional[str] = None
    threshold: Optional[float] = None
    rolling: bool = False

    @property
    def family(self) -> str:
        """:return: The name without its threshold (variants that differ only in threshold)."""
        return self.name.split('@')[0]

    def trainer_params(self) -> Dict:
        """:return: The trainer parameters that make this variant."""
        return {'ctrlz': self.supervised, 'rolling': self.rolling}

    def supervisor_params(self) -> Optional[Dict]:
        """:return: The supervisor's test and threshold, or None for the baseline."""
        if not self.supervised:
            return None
        return {'test': self.test, 'threshold': float(self.threshold)}


_VARIANT_LABEL = re.compile(r'^[A-Za-z0-9_+-]{1,40}$')


def parse_variant(name: str) -> Variant:
    """:raises ValueError: On a name that is not a variant (see :class:`Variant`)."""
    text = name.strip()
    if text == 'baseline':
        return Variant(text, supervised=False)
    base, _, threshold_text = text.partition('@')
    base, _, label = base.partition(':')
    if ':' in text and not _VARIANT_LABEL.match(label):
        raise ValueError(f'variant {name!r}: label {label!r} must be letters, digits, "_", "-" '
                         'or "+"')
    threshold = _parse_threshold(name, threshold_text)
    if not base.startswith('ctrlz-'):
        raise ValueError(f'unknown variant {name!r}: expected baseline, ctrlz-<test>[@t] or '
                         f'ctrlz-rolling[-<test>][@t] with test one of {", ".join(TESTS)}')
    rest = base[len('ctrlz-'):]
    rolling = False
    if rest == 'rolling' or rest.startswith('rolling-'):
        rolling = True
        rest = rest[len('rolling-'):] if rest != 'rolling' else 'mann_whitney'
    if rest not in TESTS:
        raise ValueError(f'variant {name!r}: unknown test {rest!r} (one of {", ".join(TESTS)})')
    return Variant(text, supervised=True, test=rest, threshold=threshold, rolling=rolling)


def _parse_threshold(name: str, text: str) -> float:
    if not text:
        return DEFAULT_THRESHOLD
    try:
        threshold = float(text)
    except ValueError:
        raise ValueError(f'variant {name!r}: threshold {text!r} is not a number') from None
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f'variant {name!r}: threshold must be in [0, 1]')
    return threshold


def variant_order(names: Iterable[str]) -> List[str]:
    """:return: The distinct names, baseline first, then by family and threshold."""
    def key(name):
        if name == 'baseline':
            return (0, '', 0.0)
        v = parse_variant(name)
        return (1, v.family, v.threshold)
    return sorted(set(names), key=key)
