# No geometric-consistency penalty: plain cross-entropy (the penalty is 1 everywhere).
defaults:
  - default
  - _self_

enabled: false
