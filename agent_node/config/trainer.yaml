# Parameters of the ctrlz trainer, with their defaults (one per TrainerConfig field;
# `ros2 param describe` shows each one's help). Use it as a template:
#   ros2 run agent_node trainer --ros-args -r __ns:=/robot1 --params-file trainer.yaml
# Every parameter but progress_period_s is read-only once the trainer runs.
/**:
  ros__parameters:
    preset: none
    env: InvertedPendulum-v5
    algo: td3
    seed: 0
    total_steps: 1000000
    ctrlz: true
    train_episodes: 30
    eval_episodes: 20
    eval_actions: explore
    learn_from_eval: true
    warmup_checkpoints: false
    reevaluate_reverts: false
    revert_lr_factor: 1.0
    rolling: false
    lr: 0.001
    optimizer: rmsprop
    batch_size: 100
    tau: 0.005
    discount: -1.0
    expl_noise: 0.1
    policy_noise: 0.2
    noise_clip: 0.5
    noise_scale: absolute
    policy_freq: 2
    start_steps: -1
    hidden: [400, 300]
    reinforce_hidden: [32, 32]
    reinforce_log_std: 0.0
    buffer_size: 1000000
    device: cpu
    perturb_seed: -1
    max_local_checkpoints: 100
    output_dir: ''
    run_id: ''
    auth_key_file: ''
    resume: false
    resume_from: best
    resume_timeout_s: 60.0
    wait_for_supervisor_s: 0.0
    await_decision_s: 2.0
    progress_period_s: 5.0
    torch_threads: 1
    fused_update: true
