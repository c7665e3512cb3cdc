# expect: <spec> | the spec file is a character device, not a regular file
# expect-file: /dev/zero
# hostile: reading /dev/zero never ends
extends: /dev/zero
