"""scripted_policy_node: grasps by a fixed rule (the study's floors) over the same DDS contract as policy_node."""
