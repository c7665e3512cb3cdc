# expect: backend | required field 'backend' is missing
name: toy  # <--
regimes: {a: {}}
sample_dt: 0.01
state: [{name: x, signal: cart.x}]
action: [{name: push, signal: cmd.push}]
