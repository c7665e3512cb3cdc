extends: toy.yaml
name: toy_child
sample_dt: 0.01
training:
  epochs: 5
