# expect: <spec> | the spec file is a directory, not a regular file
# expect-file: ../good
extends: ../good
