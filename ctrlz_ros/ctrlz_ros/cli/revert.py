"""``ctrlz revert NS ID``: ask a trainer to restore one of its checkpoints, by hand."""

from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import revert_request_to_srv, revert_result_from_srv
from ctrlz_msgs_py.records import RevertRequest

from . import CliError, FAILED


def run(args) -> int:
    from rcl_interfaces.srv import SetParametersAtomically

    from .session import Session, wait
    ns = names.normalize_namespace(args.namespace)
    request = RevertRequest(args.checkpoint_id, args.reason, float('nan'), args.sha256 or '')
    service = names.revert_service(ns)
    with Session('ctrlz_revert') as session:
        client = session.node.create_client(SetParametersAtomically, service)
        wait(client.service_is_ready, args.timeout, f'no trainer serves {service}')
        future = client.call_async(revert_request_to_srv(request))
        wait(future.done, args.timeout, f'no answer from {service}')
        result = revert_result_from_srv(future.result())
    if not result.successful:
        raise CliError(f'{ns or "/"}: revert to checkpoint {args.checkpoint_id} refused: '
                       f'{result.reason}', FAILED)
    print(f'{ns or "/"}: revert to checkpoint {args.checkpoint_id} accepted: {result.reason}')
    return 0


def add_parser(sub):
    p = sub.add_parser('revert', help='ask a trainer to restore a checkpoint',
                       description='Call NS/ctrlz/revert: the trainer checks the id (and the '
                       'sha256 when given) and restores at its next episode boundary.')
    p.add_argument('namespace', metavar='NS', help='trainer namespace, e.g. /robot1')
    p.add_argument('checkpoint_id', metavar='ID', type=int, help='checkpoint id')
    p.add_argument('--reason', default='manual revert (ctrlz revert)',
                   help='why, for the trainer\'s log')
    p.add_argument('--sha256', help='the checkpoint\'s content hash, checked by the trainer')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='seconds to wait for the service and its answer (default 10)')
    p.set_defaults(run=run)
