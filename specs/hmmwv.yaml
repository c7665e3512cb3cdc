# Case study I of the NRD paper: an HMMWV-class vehicle, the paper's 15-D reduced state.
name: hmmwv
description: >
  HMMWV-class 4WD vehicle on rigid flat ground and SCM deformable soil (training regimes) and on
  bumpy rigid ground (held out, zero-shot). State: body velocities, roll/pitch, body rates, the four
  normal forces and the four wheel speeds; action: steering, throttle, braking; context: terrain.
backend:
  plugin: mujoco.vehicle
  params: {vehicle: hmmwv, physics_dt: 0.002}
regimes:
  flat:
    backend: {terrain: flat}
    context: {terrain: rigid}
  soft:
    backend: {terrain: soft_soil, soil: hmmwv_demo}
    context: {terrain: deformable}
    # Gentler and shorter on soil: 12-18 s episodes, reduced top speed and steering.
    excitation: {duration_min_s: 12.0, duration_max_s: 18.0, throttle_scale: 0.7, steering_scale: 0.7}
  bumpy:
    backend: {terrain: bumpy, bump_amplitude: 0.3}
    context: {terrain: rigid}
    held_out: true
sample_dt: 0.01
state:
  - {name: vx, signal: chassis.vel_body.x}
  - {name: vy, signal: chassis.vel_body.y}
  - {name: roll, signal: chassis.roll}
  - {name: pitch, signal: chassis.pitch}
  - {name: wx, signal: chassis.ang_vel_body.x}
  - {name: wy, signal: chassis.ang_vel_body.y}
  - {name: wz, signal: chassis.ang_vel_body.z}
  - {name: Fz_fl, signal: wheel.fl.normal_force}
  - {name: Fz_fr, signal: wheel.fr.normal_force}
  - {name: Fz_rl, signal: wheel.rl.normal_force}
  - {name: Fz_rr, signal: wheel.rr.normal_force}
  - {name: w_fl, signal: wheel.fl.omega}
  - {name: w_fr, signal: wheel.fr.omega}
  - {name: w_rl, signal: wheel.rl.omega}
  - {name: w_rr, signal: wheel.rr.omega}
action:
  - {name: steering, signal: driver.steering}
  - {name: throttle, signal: driver.throttle}
  - {name: braking, signal: driver.braking}
context:
  terrain: {values: [rigid, deformable]}
derived:
  pose:
    plugin: planar_pose
    inputs: {vx: vx, vy: vy, yaw_rate: wz}
    # In closed-loop transfer the pose is read from the simulator, not integrated.
    truth: {x: chassis.pos.x, y: chassis.pos.y, yaw: chassis.yaw}
collection:
  excitation:
    plugin: vehicle_maneuvers
    params: {duration_min_s: 20.0, duration_max_s: 20.0}
  # CPU-sized default: about 5 minutes on 2 cores with backend version 6 (the paper's 82k flat / 2k soil
  # episodes are `paper`).
  episodes: {flat: 240, soft: 120, bumpy: 20}
  warmup_s: 1.0
  val_ratio: 0.2
  seed: 0
  workers: 2
model:
  # CPU-sized: 4 layers / 4 heads / 128 wide, 32-step context (the paper's 8/8/256/128 is the `paper` profile).
  # Rotary positions and a 3-step attention window so that PPO streams (one token per step from a KV cache);
  # the receptive field is 4 x (3 - 1) + 1 = 9 tokens (the paper re-runs the last k = 16 of 128 tokens).
  plugin: causal_transformer
  params: {n_layer: 4, n_head: 4, n_embd: 128, context: 32, position: rope, window: 3}
training:
  # CPU-sized: 20 epochs x 300 batches (the paper's 80 x 2000 is `paper`).
  loss: huber
  channel_weights: equal_domain_combined_std
  domain_mix: {flat: 0.75, soft: 0.25}
  batch_size: 64
  epochs: 20
  batches_per_epoch: 300
  warmup_steps: 300
selection:
  horizons_s: [10.0]
  balance: {flat: 0.5, soft: 0.5}
  episodes_per_regime: 12
task:
  plugin: trajectory_tracking
  # Terminates at the plugin's 20 m position error, as the authors' code does (the paper's text: 1 m, in
  # `paper_rules` and `paper`); transfer reports `completed` by this radius and `completed_paper` by 1 m.
  params: {reference_s: 11.0, action_repeat: 5, max_steps: 180, history: 10, preview: 10}
learner:
  plugin: rsl_rl.ppo
  # CPU-sized: 128 envs x 300 iterations, streaming (the paper: 2048 envs re-running the last k = 16 tokens
  # of a full-attention model, in `paper`).
  num_envs: 128
  references_per_regime: 20
  params: {iterations: 300, num_steps_per_env: 64, num_mini_batches: 4}
transfer:
  references_per_regime: 20
refine:
  # A round fine-tunes the NRD for 3 epochs and re-learns the policy from the previous round's for 100 PPO
  # iterations, so that 3 rounds cost about what the base NRD and policy did.
  epochs: 3
  learner: {iterations: 100}
search:
  # The paper's ablations as one search: with/without the Fz block, with/without the wheel-speed block,
  # with/without the terrain context, two history lengths: 2 x 2 x 2 x 2 = 16 candidates, each trained once
  # (grid; the first value of each dimension is the spec's own candidate, trial 0). Candidates whose
  # open-loop score S is within 1.5x of the best so far also learn a policy and transfer.
  groups:
    normal_forces: [Fz_fl, Fz_fr, Fz_rl, Fz_rr]
    wheel_speeds: [w_fl, w_fr, w_rl, w_rr]
  context: [true, false]
  history: [32, 16]
  n_trials: 16
  level3_factor: 1.5
  transfer_metric: {column: median_xy_rmse}
profiles:
  smoke:
    backend: {params: {settle_s: 0.5}}
    regimes:
      soft: {excitation: {duration_min_s: 4.0, duration_max_s: 4.0}}
    collection:
      excitation: {params: {duration_min_s: 4.0, duration_max_s: 4.0}}
      episodes: {flat: 4, soft: 2, bumpy: 2}
      warmup_s: 0.5
    model: {params: {n_layer: 1, n_head: 2, n_embd: 16, context: 8}}
    training: {epochs: 2, batches_per_epoch: 5, warmup_steps: 2, batch_size: 8}
    selection: {horizons_s: [2.0], episodes_per_regime: 1}
    task: {params: {reference_s: 2.0, max_steps: 30}}
    learner:
      num_envs: 8
      references_per_regime: 2
      params: {iterations: 2, num_steps_per_env: 8, actor_hidden: [32], critic_hidden: [32], num_mini_batches: 2}
    transfer: {references_per_regime: 2}
    refine: {episodes_per_regime: 2, epochs: 1, learner: {iterations: 2}}
    search: {history: [8, 4], n_trials: 4}
  no_pedal_mix:
    # The default without the both-pedals maneuvers (the data the trust loop's `abstractor probe` must find
    # the throttle-with-braking hole in).
    collection:
      excitation:
        params:
          family_weights: {multi_steer: 0.30, sustained_turn: 0.20, sine_steer: 0.15, chirp: 0.15, doublet: 0.10,
                           steer_while_braking: 0.10}
  paper_rules:
    # The paper's rules at the default sizes: an episode ends at 1 m position error (the paper's text;
    # the authors' code and the default profile: 20 m). The reward is the paper's in every profile.
    task: {params: {max_position_error: 1.0}}
  paper:
    # The paper's sizes, budgets and rules (tests/test_paper_profile_hmmwv.py checks each value against the
    # paper); needs a cluster-sized collection and a GPU.
    regimes:
      # Flat: (329 + 81) M train/val transitions / 82k episodes = 5,000 samples = 50 s at 100 Hz, + 1 s warm-up.
      flat: {excitation: {duration_min_s: 51.0, duration_max_s: 51.0}}
    collection: {episodes: {flat: 82000, soft: 2000, bumpy: 20}, workers: 16}
    model:
      params: {n_layer: 8, n_head: 8, n_embd: 256, context: 128, head_hidden: 256, position: learned, window: null}
    training: {epochs: 80, batches_per_epoch: 2000, warmup_steps: 1000}
    task: {params: {max_position_error: 1.0}}
    learner: {num_envs: 2048, nrd_context: 16, params: {iterations: 1000, num_mini_batches: 8}}
    search: {history: [128, 64]}
