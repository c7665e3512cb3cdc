# gymnasium's 2-link planar MuJoCo reacher, from the third-party distribution `abstractor-reacher`
# (examples/reacher): every plugin below except the model and the learner comes from it.
name: reacher
description: >
  gymnasium's Reacher (its own MJCF, target removed), torque-controlled at 50 Hz like gymnasium's
  Reacher-v5. State: the two joint angles and speeds; action: the two motor controls; the fingertip
  by Pinocchio forward kinematics. Task: bring the fingertip to a goal point and hold it there.
backend:
  plugin: reacher.mujoco
  params: {random_start: true, start_q1: 2.5}
regimes:
  plane: {}
# gymnasium's frame skip: two 0.01 s RK4 steps per sample.
sample_dt: 0.02
state:
  - {name: joint0, signal: reacher.q.joint0}
  - {name: joint1, signal: reacher.q.joint1}
  - {name: joint0_rate, signal: reacher.qd.joint0}
  - {name: joint1_rate, signal: reacher.qd.joint1}
action:
  - {name: joint0_ctrl, signal: reacher.ctrl.joint0}
  - {name: joint1_ctrl, signal: reacher.ctrl.joint1}
derived:
  tip:
    # Pinocchio reads the backend's own generated MJCF; the fingertip is the origin of its body.
    plugin: pinocchio_fk
    params:
      model: python://abstractor_reacher.model:reacher_xml
      points: {tip: {frame: fingertip}}
    inputs: {joint0: joint0, joint1: joint1}
collection:
  excitation:
    plugin: reacher_torques
    params: {duration_s: 3.0, max_ctrl: 0.3}
  episodes: {plane: 1500}
  # Record from the rest start: the transfer's evaluation starts are rest starts too.
  warmup_s: 0.0
  val_ratio: 0.15
  seed: 0
  workers: 2
model:
  plugin: causal_transformer
  params: {n_layer: 2, n_head: 4, n_embd: 64, context: 16, position: rope, window: 8}
training:
  loss: mse
  batch_size: 128
  epochs: 10
  batches_per_epoch: 300
  warmup_steps: 300
selection:
  trajectory: tip
  horizons_s: [0.5, 1.0]
  episodes_per_regime: 24
  # The workspace is a 0.21 m disc: paths shorter than 2 cm are not scored.
  min_distance_m: 0.02
task:
  plugin: reacher_reach
  params: {max_ctrl: 0.3, max_steps: 75, reference_s: 0.1, history: 1}
learner:
  plugin: rsl_rl.ppo
  num_envs: 256
  references_per_regime: 400
  params:
    iterations: 300
    num_steps_per_env: 32
    learning_rate: 3.0e-4
    desired_kl: 0.01
    gamma: 0.98
    num_learning_epochs: 5
    num_mini_batches: 4
    entropy_coef: 0.003
    actor_hidden: [128, 128]
    critic_hidden: [128, 128]
transfer:
  references_per_regime: 50
  seed: 12345
profiles:
  smoke:
    collection: {episodes: {plane: 16}}
    model: {params: {n_layer: 1, n_head: 2, n_embd: 16, context: 8, window: 4}}
    training: {epochs: 2, batches_per_epoch: 5, warmup_steps: 2, batch_size: 8}
    selection: {episodes_per_regime: 2}
    task: {params: {max_steps: 20}}
    learner:
      num_envs: 8
      references_per_regime: 4
      params: {iterations: 2, num_steps_per_env: 8, actor_hidden: [32], critic_hidden: [32], num_mini_batches: 2}
    transfer: {references_per_regime: 3}
  paper:
    # GPU-sized: the paper's model and PPO batch.
    collection: {episodes: {plane: 10000}, workers: 16}
    model: {params: {n_layer: 3, n_head: 4, n_embd: 128, context: 16, position: learned, window: null}}
    training: {batch_size: 256, epochs: 40, batches_per_epoch: 1500, warmup_steps: 1000}
    learner: {num_envs: 4096, nrd_context: 16, params: {iterations: 1000, actor_hidden: [256, 128, 64], critic_hidden: [256, 128, 64]}}
