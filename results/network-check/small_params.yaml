# The rotated-input network (the default before the shared trunk), fp32 pinned.
/**/policy_node:
  ros__parameters:
    network: small
    precision: fp32
