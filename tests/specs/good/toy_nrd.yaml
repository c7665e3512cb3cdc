# The toy cart with an NRD model: a tiny causal transformer, a planar pose to roll out, a small budget.
extends: toy.yaml
name: toy_nrd
state:
  - {name: x, signal: cart.x}
  - {name: v, signal: cart.v}
  - {name: yaw_rate, signal: cart.yaw_rate}
  # Circular in the catalog: unwrapped per episode before differencing. Stands in for vy below.
  - {name: heading, signal: cart.heading}
derived:
  heading: {plugin: toy.heading, inputs: {yaw_rate: yaw_rate}}
  pose: {plugin: planar_pose, inputs: {vx: v, vy: heading, yaw_rate: yaw_rate}}
collection:  # complete (tests/test_schema.py validates each file on its own)
  excitation: {plugin: toy.steps, params: {duration_s: 2.0}}
  episodes: {smooth: 6, rough: 5}
  workers: 1
model:
  plugin: causal_transformer
  params: {n_layer: 1, n_head: 2, n_embd: 16, context: 8}
training:
  channel_weights: equal_domain_combined_std
  batch_size: 16
  epochs: 3
  batches_per_epoch: 4
  warmup_steps: 2
  lr: 0.003
selection:
  horizons_s: [0.5, 0.8]
  episodes_per_regime: 2
  min_distance_m: 0.05
