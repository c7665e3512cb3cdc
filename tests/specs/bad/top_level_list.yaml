# expect: <spec> | must be a YAML mapping
- name: toy  # <--
