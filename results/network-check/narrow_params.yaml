# The rotated-input network at half the channels (width 16: 1.08 GMAC a decision against 4.10), fp32 pinned.
/**/policy_node:
  ros__parameters:
    network: narrow
    precision: fp32
