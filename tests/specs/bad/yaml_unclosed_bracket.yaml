# expect: <spec> | YAML syntax error
name: toy
backend: {plugin: toy.cart
regimes: {a: {}}  # <--
