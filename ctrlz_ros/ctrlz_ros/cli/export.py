"""``ctrlz export --store DIR NS ID OUT``: a stored checkpoint's actor, for deployment.

The checkpoint holds the whole learning state (``<module>/<key>`` tensors, optimizers,
counters); the actor is the ``actor/`` module (TD3, DDPG) or ``policy/`` (REINFORCE). OUT is a
plain safetensors file of that module's state_dict (keys without the prefix), with the
checkpoint's metadata; ``--pt`` also writes it as a ``torch.save`` state_dict.
"""

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import CheckpointError, decode_checkpoint

from . import CliError, FAILED, help_text
from .history import open_store, scope

ACTOR_MODULES = ('actor', 'policy')


def actor_tensors(tensors, module: str = ''):
    """
    :param tensors: A decoded checkpoint's tensors.
    :param module: The module to take; empty: the first of :data:`ACTOR_MODULES` present.
    :return: ``(module, state_dict)`` with the module prefix removed.
    :raises CliError: If there is no such module.
    """
    modules = sorted({name.split('/', 1)[0] for name in tensors if '/' in name})
    candidates = [module] if module else [m for m in ACTOR_MODULES if m in modules]
    if not candidates or candidates[0] not in modules:
        raise CliError(f'no {module or " or ".join(ACTOR_MODULES)} module in the checkpoint '
                       f'(it has: {", ".join(modules) or "none"}); pick one with --module',
                       FAILED)
    prefix = candidates[0] + '/'
    return candidates[0], {name[len(prefix):]: value for name, value in tensors.items()
                           if name.startswith(prefix)}


def run(args) -> int:
    from safetensors.numpy import save_file

    ns = names.normalize_namespace(args.namespace)
    store = scope(open_store(args.store), ns, args.run_id)
    path = store.checkpoint_path(ns, args.checkpoint_id)
    if not path.is_file():
        raise CliError(f'no stored weights for checkpoint {args.checkpoint_id} of {ns or "/"} '
                       f'in {store.directory} (see `ctrlz history {ns or "/"} --store '
                       f'{args.store}`)', FAILED)
    try:
        checkpoint = decode_checkpoint(path.read_bytes())  # verifies the content hash
    except CheckpointError as exc:
        raise CliError(f'{path}: {exc}', FAILED) from None
    module, state = actor_tensors(checkpoint.tensors, args.module)
    meta = checkpoint.meta
    metadata = {'ctrlz.checkpoint_id': str(meta.checkpoint_id), 'ctrlz.run_id': meta.run_id,
                'ctrlz.algorithm': meta.algorithm, 'ctrlz.env_step': str(meta.env_step),
                'ctrlz.sha256': meta.sha256, 'ctrlz.module': module,
                **{k: v for k, v in meta.extra.items() if k == 'config'}}
    save_file(state, args.out, metadata=metadata)
    print(f'{args.out}: {module} of checkpoint {meta.checkpoint_id} ({meta.algorithm}, '
          f'{len(state)} tensors, sha256 of the checkpoint {meta.sha256[:12]} verified)')
    if args.pt:
        try:
            import torch
        except ImportError:
            raise CliError('--pt needs torch, which is not installed here', FAILED) from None
        torch.save({k: torch.from_numpy(v.copy()) for k, v in state.items()}, args.pt)
        print(f'{args.pt}: the same state_dict for torch.load(..., weights_only=True)')
    return 0


def add_parser(sub):
    p = sub.add_parser('export', help="write a stored checkpoint's actor as safetensors",
                       description=help_text(__doc__))
    p.add_argument('--store', required=True, metavar='DIR', help="the supervisor's store_dir")
    p.add_argument('--run', dest='run_id', default=None, metavar='RUN_ID',
                   help='the trainer run (default: the one that changed last)')
    p.add_argument('namespace', metavar='NS', help='trainer namespace, e.g. /robot1')
    p.add_argument('checkpoint_id', metavar='ID', type=int, help='checkpoint id')
    p.add_argument('out', metavar='OUT', help='the safetensors file to write')
    p.add_argument('--pt', metavar='FILE', help='also write a torch state_dict .pt file')
    p.add_argument('--module', default='', help='module to export (default: actor, or policy)')
    p.set_defaults(run=run)
