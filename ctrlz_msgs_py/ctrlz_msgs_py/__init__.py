"""The ctrlz wire contract over standard ROS 2 interfaces.

Nothing here is node logic: topic and service names (:mod:`.names`), QoS profiles
(:mod:`.qos`), the contract's records (:mod:`.records`), the safetensors checkpoint codec
(:mod:`.codec`) and pure functions between records and standard messages (:mod:`.convert`).
The supervisor (``ctrlz_ros``) and the trainer (``agent_node``) both import this package and
never each other.
"""

# The names below load their module on first use (PEP 562), so that importing a light
# submodule (``ctrlz_msgs_py.entry``, ``names``) does not pull in numpy and safetensors.
_LAZY = {
    **dict.fromkeys(('ContractError', 'Evaluation', 'EpisodeReturn', 'RevertRequest',
                     'RevertResult', 'SupervisorStatus'), '.records'),
    **dict.fromkeys(('Checkpoint', 'CheckpointError', 'CheckpointMeta', 'FORMAT_VERSION',
                     'content_sha256', 'decode_checkpoint', 'decode_checkpoint_meta',
                     'encode_checkpoint'), '.codec'),
}
__all__ = sorted(_LAZY)


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    from importlib import import_module
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value
    return value
