# A valid spec over the toy cart backend; the malformed corpus in ../bad derives from it.
name: toy
description: cart on a rail
backend: {plugin: toy.cart, params: {mass: 2.0}}
regimes:
  smooth: {backend: {damping: 0.5}, context: {surface: slick}}
  rough: {backend: {damping: 3.0, noise: 0.1}, context: {surface: sticky}}
  icy: {backend: {damping: 0.05}, context: {surface: slick}, held_out: true}
sample_dt: 0.02
state:
  - {name: x, signal: cart.x}
  - {name: v, signal: cart.v}
  - {name: yaw_rate, signal: cart.yaw_rate}
action:
  - {name: push, signal: cmd.push, range: [-1, 1]}
  - {name: twist, signal: cmd.twist}
context:
  surface: {values: [slick, sticky]}
derived:
  heading: {plugin: toy.heading, inputs: {yaw_rate: yaw_rate}}
collection:
  excitation: {plugin: toy.steps, params: {duration_s: 2.0}}
  episodes: {smooth: 8, rough: 4}
training:
  domain_mix: {smooth: 0.75, rough: 0.25}
  epochs: 3
selection:
  balance: {smooth: 0.5, rough: 0.5}
  horizons_s: [1.0]
transfer: {references_per_regime: 4}
search:
  groups: {rates: [yaw_rate]}
  context: [true, false]
profiles:
  smoke:
    collection: {episodes: {smooth: 2, rough: 1}}
    training: {epochs: 1}
  paper:
    training: {epochs: 80, batches_per_epoch: 2000}
