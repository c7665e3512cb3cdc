# expect: description | '2001-13-45' is not a valid timestamp (month must be in 1..12)
extends: ../good/toy.yaml
description: 2001-13-45  # <--
