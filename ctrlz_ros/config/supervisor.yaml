# Parameters of the ctrlz supervisor, with their defaults (one per SupervisorConfig field in
# ctrlz_ros/ctrlz_ros/core/config.py; the README's "Supervisor parameters" table says what each one
# means, `ros2 param describe` shows each one's help). Use it as a template:
#   ros2 run ctrlz_ros supervisor --ros-args --params-file supervisor.yaml
#   ros2 launch ctrlz_ros supervisor.launch.py params_file:=supervisor.yaml
# trainers: ["*"] is discovery (every */ctrlz/evaluation on the graph); to supervise a fixed
# list, write e.g.  trainers: ["/robot1", "/robot2"]  (never trainers: [], which rcl's
# parameter-file parser refuses).
/**:
  ros__parameters:
    preset: none
    trainers: ["*"]
    test: mann_whitney
    threshold: 0.1
    ties: half
    history: all
    k: 10
    max_history: 10000
    store_dir: ''
    discovery_period_s: 2.0
    diagnostics_period_s: 1.0
    revert_attempts: 5
    revert_backoff_s: 0.5
    max_reverts_per_checkpoint: 0
    revert_timeout_s: 5.0
    max_checkpoint_bytes: 268435456
    max_returns: 100000
    stale_after_s: -1.0
    auth_key_file: ''
    lock_safety_parameters: false
    freeze_heap: true
    tune_malloc: true
    max_id_step: 1000
    max_weights_bytes: 1073741824
    max_runs: 4
