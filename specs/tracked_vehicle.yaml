# Case study II of the NRD paper, the vehicle half: the 3-D planar state of a skid-steered M113-class
# tracked vehicle, driven to goal points 20-40 m away. The arm is held at home as mounted mass.
name: tracked_vehicle
description: >
  M113-class tracked vehicle with a 4-DOF arm folded at home, on rigid flat ground. State: body-frame
  velocities vx, vy and the yaw rate; action: skid steering, throttle, braking; pose integrated
  analytically. Task: reach goals 20-40 m away at any bearing (10 Hz control over the 50 Hz model).
backend:
  plugin: mujoco.tracked
  params: {vehicle: m113, physics_dt: 0.002}
regimes:
  flat:
    backend: {mode: drive, terrain: flat}
sample_dt: 0.02
state:
  # vx >= 0 (the paper bounds nothing): the M113 has no reverse gear, and an unbounded NRD let PPO "reverse".
  - {name: vx, signal: chassis.vel_body.x, bounds: [0.0, null]}
  - {name: vy, signal: chassis.vel_body.y}
  - {name: wz, signal: chassis.ang_vel_body.z}
action:
  - {name: steering, signal: driver.steering}
  - {name: throttle, signal: driver.throttle}
  - {name: braking, signal: driver.braking}
derived:
  pose:
    plugin: planar_pose
    inputs: {vx: vx, vy: vy, yaw_rate: wz}
    # In closed-loop transfer the pose is read from the simulator, not integrated.
    truth: {x: chassis.pos.x, y: chassis.pos.y, yaw: chassis.yaw}
collection:
  excitation:
    plugin: tracked_maneuvers
    params: {duration_min_s: 12.0, duration_max_s: 16.0}
  # CPU-sized default (the paper: 2,160 episodes, 1.4 M transitions).
  episodes: {flat: 300}
  # Recording starts almost at rest, so episode starts are slow warm-starts for the goal task.
  warmup_s: 0.1
  val_ratio: 0.15
  seed: 0
  workers: 2
model:
  # The paper's 3 layers / 4 heads / 96 wide (0.34 M parameters), with rotary positions and an
  # 8-step attention window so that rollouts stream (receptive field 22 <= the 32-step training window).
  plugin: causal_transformer
  params: {n_layer: 3, n_head: 4, n_embd: 96, context: 32, position: rope, window: 8}
training:
  loss: mse
  batch_size: 128
  epochs: 10
  batches_per_epoch: 300
  warmup_steps: 300
selection:
  horizons_s: [5.0]
  balance: {flat: 1.0}
  episodes_per_regime: 12
task:
  plugin: planar_goal_reach
  # max_steps 600 = 60 s per goal (the paper states none): a MuJoCo standstill U-turn takes about 25 s.
  # stop_speed: arrival needs a stop below 1 m/s (the paper: within 0.75 m at any speed, see paper_rules).
  # centre_bonus: up to 50 more for stopping on the goal (the paper pays none).
  # Transfer scores every policy by this rule and by the paper's (successes, successes_paper, successes_stop).
  params: {action_repeat: 5, max_steps: 600, stop_speed: 1.0, centre_bonus: 50.0}
learner:
  plugin: rsl_rl.ppo
  # CPU-sized: 512 envs (the paper: 2,048 envs, 1,500 iterations, in `paper`).
  num_envs: 512
  # Many short windows: the goal task warm-starts only from those ending below 0.5 m/s.
  references_per_regime: 400
  params:
    iterations: 400
    num_steps_per_env: 32
    learning_rate: 3.0e-4
    desired_kl: 0.01
    gamma: 0.995
    num_learning_epochs: 5
    num_mini_batches: 4
    entropy_coef: 0.005
    actor_hidden: [256, 128, 64]
    critic_hidden: [256, 128, 64]
transfer:
  # The paper's battery: 100 goals from seed 12345, a fresh scene each, then the figure-8 course at
  # figure8_size (20 m) and at the paper's ±30 m (battery figure8_paper), with the same policy.
  references_per_regime: 100
  seed: 12345
profiles:
  smoke:
    backend: {params: {settle_s: 0.3}}
    collection:
      excitation: {params: {duration_min_s: 3.0, duration_max_s: 3.0}}
      episodes: {flat: 6}
    model: {params: {n_layer: 1, n_head: 2, n_embd: 16, context: 8, window: 4}}
    training: {epochs: 2, batches_per_epoch: 5, warmup_steps: 2, batch_size: 8}
    selection: {horizons_s: [1.0], episodes_per_regime: 1, min_distance_m: 0.05}  # scored over its 1 s
    task: {params: {max_steps: 20, distance: [3.0, 5.0], max_start_speed: 5.0}}
    learner:
      num_envs: 8
      references_per_regime: 8
      params: {iterations: 2, num_steps_per_env: 8, actor_hidden: [32], critic_hidden: [32], num_mini_batches: 2}
    transfer: {references_per_regime: 2}
  paper_rules:
    # The paper's arrival rule and reward at the default sizes: arrival within 0.75 m at any speed, no
    # centre bonus (the default profile requires a stop below 1 m/s and pays up to 50 more at the centre).
    task: {params: {stop_speed: null, centre_bonus: 0.0}}
  paper:
    # The paper's sizes and rules (Secs. 5.3-5.5, Tables tab:tracked-arm-config and tab:tracked-arm-ppo,
    # METHOD.md), each checked in tests/test_paper_profile_tracked.py.
    collection: {episodes: {flat: 2160}, workers: 16}
    model: {params: {n_layer: 3, n_head: 4, n_embd: 96, context: 16, position: learned, window: null}}
    training: {epochs: 40, batches_per_epoch: 1500, warmup_steps: 1000, batch_size: 256}
    task: {params: {stop_speed: null, centre_bonus: 0.0}}
    learner:
      num_envs: 2048
      nrd_context: 16
      params:
        iterations: 1500
        num_steps_per_env: 32
        learning_rate: 3.0e-4
        schedule: adaptive
        desired_kl: 0.01
        gamma: 0.995
        lam: 0.95
        clip_param: 0.2
        num_learning_epochs: 5
        num_mini_batches: 4
        entropy_coef: 0.005
        actor_hidden: [256, 128, 64]
        critic_hidden: [256, 128, 64]
        activation: elu
