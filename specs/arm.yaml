# Case study II (arm) of the NRD paper: the tracked vehicle's 4-DOF arm reaching goal points.
name: arm
description: >
  The 4-DOF arm on the M113-class tracked vehicle, the vehicle fixed at its ride height (reach
  mode). State: the four joint angles and speeds; action: the four PD joint targets; the tool
  position by forward kinematics. Episodes end at the first arm contact or joint-limit hit, so no
  in-collision data is kept; the FK box-clearance shield guards the policy's setpoints.
backend:
  plugin: mujoco.tracked
  params: {vehicle: m113, physics_dt: 0.002}
regimes:
  reach:
    backend: {mode: reach}
sample_dt: 0.02
state:
  - {name: shoulder_yaw, signal: arm.q.shoulder_yaw}
  - {name: shoulder_pitch, signal: arm.q.shoulder_pitch}
  - {name: elbow_pitch, signal: arm.q.elbow_pitch}
  - {name: wrist_pitch, signal: arm.q.wrist_pitch}
  - {name: shoulder_yaw_rate, signal: arm.qd.shoulder_yaw}
  - {name: shoulder_pitch_rate, signal: arm.qd.shoulder_pitch}
  - {name: elbow_pitch_rate, signal: arm.qd.elbow_pitch}
  - {name: wrist_pitch_rate, signal: arm.qd.wrist_pitch}
action:
  - {name: shoulder_yaw_cmd, signal: arm.q_cmd.shoulder_yaw}
  - {name: shoulder_pitch_cmd, signal: arm.q_cmd.shoulder_pitch}
  - {name: elbow_pitch_cmd, signal: arm.q_cmd.elbow_pitch}
  - {name: wrist_pitch_cmd, signal: arm.q_cmd.wrist_pitch}
derived:
  ee:
    plugin: pinocchio_fk
    params:
      model: package://plugins.tracked/assets/tracked_arm.xml
      # The tool centre point, between the fingertips, in the end effector's body frame.
      points: {tool: {frame: end_effector, offset: [0.18, 0.0, 0.0]}}
    inputs:
      shoulder_yaw: shoulder_yaw
      shoulder_pitch: shoulder_pitch
      elbow_pitch: elbow_pitch
      wrist_pitch: wrist_pitch
collection:
  excitation:
    plugin: arm_targets
    params: {duration_s: 4.0, retarget_s: 1.0}
  # CPU-sized default (the paper: 15,000 episodes, in `paper`).
  episodes: {reach: 3000}
  warmup_s: 0.2
  val_ratio: 0.15
  seed: 0
  workers: 2
model:
  # CPU-sized: 3 layers / 4 heads / 128 wide, context 16, banded attention (window 8) so it streams
  # from a KV cache in PPO; the paper's 5/8/256 is the `paper` profile.
  plugin: causal_transformer
  params: {n_layer: 3, n_head: 4, n_embd: 128, context: 16, position: rope, window: 8}
training:
  loss: mse
  batch_size: 128
  epochs: 20
  batches_per_epoch: 300
  warmup_steps: 300
selection:
  # The paper's arm score: end-effector drift by FK at 0.5 s (scored), also 2 s.
  trajectory: ee
  horizons_s: [0.5, 2.0]
  episodes_per_regime: 24
  min_distance_m: 0.1
task:
  plugin: arm_reach
  params:
    q: [shoulder_yaw, shoulder_pitch, elbow_pitch, wrist_pitch]
    qd: [shoulder_yaw_rate, shoulder_pitch_rate, elbow_pitch_rate, wrist_pitch_rate]
    setpoint: [shoulder_yaw_cmd, shoulder_pitch_cmd, elbow_pitch_cmd, wrist_pitch_cmd]
    # Goals are drawn as configurations within the model's joint limits and placed by its FK.
    model: package://plugins.tracked/assets/tracked_arm.xml
    tool_frame: end_effector
    tool_offset: [0.18, 0.0, 0.0]
    max_delta: [0.05, 0.04, 0.04, 0.04]
    reference_s: 0.2
    history: 1
    action_repeat: 1
    max_steps: 200
    # Not in the paper: the exp term is flat beyond a few decimetres, and progress gives far goals a gradient.
    progress_weight: 10.0
    # Bonus and termination inside the 0.05 m success radius, leaving room for the model's error.
    bonus_radius: 0.035
shield:
  plugin: fk_box_clearance
  params:
    model: package://plugins.tracked/assets/tracked_arm.xml
    # The shoulder stands on the roof; the biceps, 0.35 m above it, gets the thin pad so the tool
    # can still reach the ground in front of the hull.
    mounted_links: [shoulder]
    proximal_links: [biceps]
    # The M113 hull and the ground at the design ride height, in the arm-base frame (m).
    vehicle_box_min: [-4.22, -0.85, -1.38]
    vehicle_box_max: [0.164, 0.85, 0.0]
    ground_z: -1.83
    # The paper holds the setpoint, which leaves an arm stalled against the hull; project slides along it.
    fallback: project
learner:
  plugin: rsl_rl.ppo
  # CPU-sized: 256 envs, 500 iterations, the learner's default [512, 256, 128] networks (the paper's 4096,
  # 1500 and [256, 128, 64] are in `paper`); the paper's PPO settings otherwise. On one core of a 2-core
  # machine, the other core busy, an iteration takes about 12.8 s (1.8 h for 500; 2026-12-18): 6.1 s of
  # env steps, the shield's compiled `project` filter 3.2 s of them, and 5.8 s of PPO update.
  num_envs: 256
  references_per_regime: 200
  params:
    iterations: 500
    learning_rate: 1.0e-4
    desired_kl: 0.005
    gamma: 0.99
    num_steps_per_env: 64
    num_learning_epochs: 3
    num_mini_batches: 16
    entropy_coef: 0.001
transfer:
  references_per_regime: 100
  seed: 12345
search:
  # Retain the joint angles q as learned channels (the paper, the spec itself) or integrate them from the
  # predicted rates (trapezoidal, q_{t+1} = q_t + dt (qd_t + qd_{t+1}) / 2; q stays a model input but is
  # not learned): ranked by the open-loop end-effector drift S. Only the better S climbs to level 3 (a
  # policy learned in its NRD and transferred); for the spec's own candidate that reuses `abstractor run`'s.
  alternatives:
    q:
      retained: {}
      integrated:
        overrides:
          state.0.integral_of: shoulder_yaw_rate
          state.1.integral_of: shoulder_pitch_rate
          state.2.integral_of: elbow_pitch_rate
          state.3.integral_of: wrist_pitch_rate
  n_trials: 2
  level3_factor: 1.0
  transfer_metric: {column: success_rate, direction: maximize}
profiles:
  smoke:
    backend: {params: {settle_s: 0.5}}
    collection: {episodes: {reach: 16}}
    model: {params: {n_layer: 1, n_head: 2, n_embd: 16, context: 8, window: 4}}
    training: {epochs: 2, batches_per_epoch: 5, warmup_steps: 2, batch_size: 8}
    selection: {episodes_per_regime: 2}
    task: {params: {max_steps: 20}}
    learner:
      num_envs: 8
      references_per_regime: 4
      params: {iterations: 2, num_steps_per_env: 8, actor_hidden: [32], critic_hidden: [32], num_mini_batches: 2}
    transfer: {references_per_regime: 3}
  paper_rules:
    # The paper's reward and shield rule at the default sizes; the rejection penalty stays the task's
    # default (0.5): the paper penalizes a rejection but gives no magnitude.
    task:
      params:
        progress_weight: 0.0
        bonus_radius: null
        success_radius: 0.05
        success_bonus: 150.0
        distance_scale: 0.15
        action_rate_weight: 0.02
    shield: {params: {fallback: hold}}
  paper:
    # The paper's sizes (Table tab:tracked-arm-config, tab:tracked-arm-ppo) and its rules (as paper_rules).
    collection: {episodes: {reach: 15000}, workers: 16}
    model: {params: {n_layer: 5, n_head: 8, n_embd: 256, context: 16, head_hidden: 256, position: learned, window: null}}
    training: {batch_size: 256, epochs: 80, batches_per_epoch: 1500, warmup_steps: 1000}
    task:
      params:
        progress_weight: 0.0
        bonus_radius: null
        success_radius: 0.05
        success_bonus: 150.0
        distance_scale: 0.15
        action_rate_weight: 0.02
    shield: {params: {fallback: hold}}
    learner:
      num_envs: 4096
      nrd_context: 16
      params:
        iterations: 1500
        actor_hidden: [256, 128, 64]
        critic_hidden: [256, 128, 64]
        activation: elu
        learning_rate: 1.0e-4
        desired_kl: 0.005
        gamma: 0.99
        num_steps_per_env: 64
        num_learning_epochs: 3
        num_mini_batches: 16
        entropy_coef: 0.001
