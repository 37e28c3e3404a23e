# The replay-tail study v2, fixed before any of its runs (`grasp_cell study --protocol` reads this file).
# Question: does replaying the most recent experiences (replay tail) help a grasping DQN through a shift,
# where the old task is incomplete (novelty) or wrong (conflict)? Every choice below was made before seeing
# a result of these protocols; none may change after (a new question needs a new protocol file).
schema: 2
name: study-v2
attempts: 2000          # training grasp attempts per run
shift_after: 1000       # the task changes after this many
seeds: [0, 1, 2, 3, 4]  # seed k: policy seed k, training sim seeds 1000 k + segment index (same scenes for every agent)
# Order = priority: the runs go tier by tier (tail and prioritized, then the floors and the oracle, then
# tail_prioritized, then uniform), seed by seed inside a tier, so a cut removes strategies, never seeds.
strategies: [tail, prioritized, tail_prioritized, uniform]
floors: [random, heuristic]
oracle: true
# Frozen probes (learning off, greedy, fixed scenes) after these many training attempts; denser after the
# shift, where recovery happens: at 250-attempt spacing alone every recovery would read 0, 250 or 500.
probe_points: [0, 250, 500, 750, 1000, 1050, 1100, 1150, 1250, 1500, 1750, 2000]
probe_attempts: 30      # grasps per probe and task (binomial sd at 90 %: 5.5 points per probe)
recovery_final_points: [1750, 2000]  # the post-shift probe's final value: mean of the last two probes (halves its noise)
# Identical learner settings for every strategy: the defaults the learner was last tuned to on the earlier
# protocol (grasp_cell screen: lr 3e-4, batch 8), pinned here so later default changes cannot move them.
# Replay ratio: every action trains once on its own experience plus batch_size = 8 replayed ones, for every
# strategy. tail: uniform over the last 64; tail_prioritized: each draw from that tail with p = 0.5, else
# prioritized; prioritized: power law (exponent 2) over surprise rank, whole memory; uniform: whole memory.
# The memory (10 000) holds every experience of a run (about 2300 with pushes), so nothing is evicted.
learner:
  lr: 0.0003
  batch_size: 8
  gamma: 0.5
  tail_length: 64
  tail_fraction: 0.5
  priority_exponent: 2.0
  replay_capacity: 10000
  epsilon_start: 0.5
  epsilon_end: 0.05
  epsilon_decay_steps: 400.0
  network: small
  # fp32 arithmetic on every machine: the runs so far ran on CPUs without native bf16, where the node's
  # precision 'auto' is fp32; on a CPU with native bf16 'auto' would switch the trunk to bf16 mid-study
  precision: fp32
sim:
  num_objects: 8
  camera_rate: 0.5
# Probe scenes: at most 8 actions each (so a probe of 30 grasps sees at least 4 scenes, mostly cluttered as in
# training), a reset after 10 failed actions in a row; the same two scene sequences for every probe, agent and seed.
probe_sim:
  max_scene_actions: 8
  max_failed_actions: 10
# A probe measures the frozen grasp network: grasp-only, so every probe action is a grasp. With pushes allowed
# an untrained or a shifted network can push for hundreds of actions before its 30th grasp.
probe_policy:
  grasp_only: true
probe_seeds: {pre: 990001, post: 990002}
protocols:
  novelty:
    # After the shift the held-out irregular class alone, not mixed with blocks: with blocks still in half of
    # the training objects, the pre-shift task keeps being trained and forgetting is suppressed by design;
    # alone, the pre-shift probe measures forgetting and the post-shift probe adaptation, cleanly.
    metric: success
    pre: {object_set: blocks}
    post: {object_set: irregular}
  conflict:
    # Targeted mode: +1 for lifting the target, -1 for another object. After the shift the target changes from
    # cube to cylinder: lifting a cube (+1 for 1000 attempts) now earns -1, so old memories are wrong, not
    # just incomplete. Both shapes are in every scene's draw before and after. Grasp-only, as every targeted
    # run (with one target per scene a push series is worth as much as the target grasp at gamma 0.5).
    metric: target_hit
    pre: {object_set: blocks, target_shape: cube}
    post: {object_set: blocks, target_shape: cylinder}
    policy: {grasp_only: true}
    # The oracle grasps the top object of the scene markers whatever the target: no ceiling for a targeted task.
    skip: [oracle]
notes: >
  Floors (random, heuristic) and the oracle learn nothing, so they run only the post-shift segments, on the
  learners' post-shift scenes (same sim seeds), and one probe per task. Statistics: per strategy the mean over
  seeds with a seed-level Student-t 95 % interval; per strategy pair the paired difference (same seeds, same
  scenes) with its t interval. Forgetting: best pre-shift-task probe at or before the shift minus that probe at
  2000. Recovery: training attempts after the shift until the post-shift-task probe first reaches 90 % of its
  final value; also on the training curve (last-50 success at 90 % of the last 250).
