# expect: extends | cyclic extends
# expect-file: extends_cycle_b.yaml
extends: extends_cycle_b.yaml  # <--
