"""The ctrlz wire contract over standard ROS 2 interfaces.

Nothing here is node logic: topic and service names (:mod:`.names`), QoS profiles
(:mod:`.qos`), the contract's records (:mod:`.records`), the safetensors checkpoint codec
(:mod:`.codec`) and pure functions between records and standard messages (:mod:`.convert`).
The supervisor (``ctrlz_ros``) and the trainer (``agent_node``) both import this package and
never each other.
"""

from .records import (  # noqa: F401
    ContractError, Evaluation, EpisodeReturn, RevertRequest, RevertResult, SupervisorStatus,
)
from .codec import (  # noqa: F401
    Checkpoint, CheckpointError, CheckpointMeta, FORMAT_VERSION, content_sha256,
    decode_checkpoint, decode_checkpoint_meta, encode_checkpoint,
)
