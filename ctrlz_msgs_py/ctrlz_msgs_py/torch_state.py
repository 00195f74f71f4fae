"""Learning state of torch modules and optimizers as named numpy arrays, bit for bit.

A checkpoint holds *every* ``state_dict`` of a learner: networks, target networks and
optimizers (moments, step counts and param groups), so that a Ctrl-Z revert resumes learning
exactly where the checkpoint left it. :func:`state_tensors` flattens them into one
``name -> np.ndarray`` mapping, which :func:`ctrlz_msgs_py.codec.encode_checkpoint` writes as
safetensors (never pickle: checkpoints cross the network). Names:

==============================  =============================================================
``<module>/<key>``              a module's state dict entry, e.g. ``actor/net.0.weight``
``<optimizer>/state/<i>/<key>`` a tensor of the optimizer state of parameter ``i``
``<optimizer>/json``            UTF-8 JSON (as uint8) of the param groups and any non-tensor
                                state, so that the content hash covers them too
``<counter>``                   an int64, e.g. ``td3/n_updates`` (the policy delay's phase)
==============================  =============================================================

Tensors are copied bit for bit (no dtype change), JSON keeps floats exactly (``repr``), so a
round trip through bytes restores a learner bitwise. 0-dim tensors (optimizer ``step``, the
counters) are stored with shape ``(1,)`` (the codec's ``np.ascontiguousarray`` would make
them so anyway) and given their shape back on load (optimizer ones are listed under
``scalars`` in the JSON). RNG streams are not learning state and are not saved.

Shared by the ctrlz trainer (``agent_node``) and the Stable-Baselines3 callback
(:mod:`ctrlz_msgs_py.sb3`); it imports torch, so nothing in the contract imports it.
"""

import json
from typing import Dict, Iterable, List, Mapping, Optional

import numpy as np
import torch

Tensors = Dict[str, np.ndarray]


def _to_numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().clone().numpy().reshape(tensor.shape or (1,))


def _from_numpy(array: np.ndarray, shape=None) -> torch.Tensor:
    # safetensors gives read-only arrays; the copy also detaches us from the caller's buffer.
    array = np.array(array, copy=True)
    return torch.from_numpy(array if shape is None else array.reshape(shape))


def state_tensors(modules: Mapping[str, torch.nn.Module],
                  optimizers: Mapping[str, torch.optim.Optimizer],
                  counters: Optional[Mapping[str, int]] = None) -> Tensors:
    """
    Flatten learning state into named arrays (copies).

    :param modules: Modules by name (their state dicts: parameters and buffers).
    :param optimizers: Optimizers by name.
    :param counters: Integer counters by name.
    :return: ``name -> np.ndarray``, ready for :func:`ctrlz_msgs_py.codec.encode_checkpoint`.
    """
    out: Tensors = {}
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            out[f'{name}/{key}'] = _to_numpy(value)
    for name, optimizer in optimizers.items():
        state = optimizer.state_dict()
        extra: Dict[str, dict] = {}
        scalars: List[str] = []
        for index, entries in state['state'].items():
            for key, value in entries.items():
                if torch.is_tensor(value):
                    out[f'{name}/state/{index}/{key}'] = _to_numpy(value)
                    if value.dim() == 0:
                        scalars.append(f'{index}/{key}')
                else:
                    extra.setdefault(str(index), {})[key] = value
        text = json.dumps({'param_groups': state['param_groups'], 'state': extra,
                           'scalars': sorted(scalars)}, sort_keys=True)
        out[f'{name}/json'] = np.frombuffer(text.encode('utf-8'), dtype=np.uint8).copy()
    for name, value in (counters or {}).items():
        out[name] = np.array([int(value)], dtype=np.int64)
    return out


# Long on purpose: every check comes before any tensor is written (all or nothing).
def load_state_tensors(tensors: Mapping[str, np.ndarray],
                       modules: Mapping[str, torch.nn.Module],
                       optimizers: Mapping[str, torch.optim.Optimizer],
                       counters: Iterable[str] = ()) -> Dict[str, int]:
    """
    Restore learning state written by :func:`state_tensors` into existing objects, in place
    (optimizers keep referring to the same parameters).

    :param tensors: The arrays, e.g. a decoded checkpoint's ``tensors``.
    :param modules: The same names as when saved.
    :param optimizers: The same names as when saved.
    :param counters: The counter names expected.
    :return: The counters' saved values by name.
    :raises ValueError: If names are missing or unexpected, or shapes differ (another algorithm
        or architecture), before anything is loaded.
    """
    counters = tuple(counters)
    expected = set(counters)
    for name, module in modules.items():
        expected.update(f'{name}/{key}' for key in module.state_dict())
    for name in optimizers:
        expected.add(f'{name}/json')
    optimizer_state = {name for name in tensors
                       if any(name.startswith(f'{o}/state/') for o in optimizers)}
    missing = sorted(expected - set(tensors))
    unexpected = sorted(set(tensors) - expected - optimizer_state)
    if missing or unexpected:
        raise ValueError(
            'checkpoint does not match this learner: '
            + (f'missing {", ".join(missing[:5])}{" ..." if len(missing) > 5 else ""}'
               if missing else '')
            + ('; ' if missing and unexpected else '')
            + (f'unexpected {", ".join(unexpected[:5])}{" ..." if len(unexpected) > 5 else ""}'
               if unexpected else ''))

    # Shapes too, before anything is loaded: a mismatch must not leave a learner half restored
    # (e.g. DDPG's one-member critic ensemble against TD3's two).
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            saved = tuple(np.shape(tensors[f'{name}/{key}']))
            if saved != (tuple(value.shape) or (1,)):
                raise ValueError(f'checkpoint does not match this learner: {name}/{key} has '
                                 f'shape {saved}, this learner {tuple(value.shape)}')
    for name, module in modules.items():
        prefix = f'{name}/'
        current = module.state_dict()
        module.load_state_dict({
            key: _from_numpy(tensors[prefix + key], shape=() if value.dim() == 0 else None)
            for key, value in current.items()})
    for name, optimizer in optimizers.items():
        saved = json.loads(bytes(np.asarray(tensors[f'{name}/json'])).decode('utf-8'))
        state: Dict[int, dict] = {int(i): dict(entries) for i, entries in saved['state'].items()}
        scalars = set(saved['scalars'])
        prefix = f'{name}/state/'
        for key, value in tensors.items():
            if key.startswith(prefix):
                index, entry = key[len(prefix):].split('/', 1)
                shape = () if f'{index}/{entry}' in scalars else None
                state.setdefault(int(index), {})[entry] = _from_numpy(value, shape)
        # JSON has no tuples; torch's param groups hold some (Adam's betas).
        groups = [{k: tuple(v) if isinstance(v, list) and k != 'params' else v
                   for k, v in group.items()} for group in saved['param_groups']]
        optimizer.load_state_dict({'state': dict(sorted(state.items())), 'param_groups': groups})
    return {name: int(np.asarray(tensors[name]).reshape(-1)[0]) for name in counters}
