"""What only the node logs say yet: the supervisor's decisions and the trainer's published
evaluations. All the log parsing of the tooling is here, and it goes once the supervisor
publishes its decisions as records (then the runner and the demo read those instead)."""

import re
from typing import Dict, List, Optional

#: A supervisor log line with a decision: "<ns>: checkpoint 3 evaluated (...): reason".
DECISION_RE = re.compile(r'checkpoint (\d+) evaluated \((.*?)\): (.*?)(?: -> revert to checkpoint '
                         r'(\d+))?\s*$')
#: The trainer's log line for each evaluation it publishes.
PUBLISHED_RE = re.compile(r'checkpoint \d+ at step \d+: evaluation')


def parse_decision(line: str) -> Optional[Dict]:
    """:return: ``{checkpoint, summary, reason, revert_to}`` of a decision line, else None."""
    m = DECISION_RE.search(line)
    if not m:
        return None
    return {'checkpoint': int(m.group(1)), 'summary': m.group(2), 'reason': m.group(3),
            'revert_to': int(m.group(4)) if m.group(4) else None}


def supervisor_decisions(log_text: str) -> List[Dict]:
    """:return: The decisions in a supervisor log, in order (see :func:`parse_decision`)."""
    return [d for d in map(parse_decision, log_text.splitlines()) if d is not None]


def evaluations_published(trainer_log_text: str) -> int:
    """:return: How many evaluations a trainer log says were published."""
    return len(PUBLISHED_RE.findall(trainer_log_text))


def live_event(node: str, line: str) -> Optional[str]:
    """
    :return: The line the demo shows for a log line of ``node`` (``'supervisor'`` or
        ``'trainer'``): a decision, or an error; None for the rest.
    """
    decision = parse_decision(line) if node == 'supervisor' else None
    if decision is not None:
        text = (f'  supervisor: checkpoint {decision["checkpoint"]} ({decision["summary"]}): '
                f'{decision["reason"]}')
        if decision['revert_to'] is not None:
            text += f' -> REVERT to checkpoint {decision["revert_to"]}'
        return text
    failed = ('[ERROR]' in line or 'failed' in line) if node == 'supervisor' else (
        '[ERROR]' in line or '[FATAL]' in line)
    return f'  {node}: ' + line.split(']: ', 1)[-1] if failed else None
