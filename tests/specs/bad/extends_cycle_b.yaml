# expect: extends | cyclic extends
# expect-file: extends_cycle_a.yaml
extends: extends_cycle_a.yaml  # <--
