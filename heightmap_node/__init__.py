"""heightmap_node: RGB-D frames -> world points -> orthographic colour and depth heightmaps.

`projection` is the fast, ROS-free core (numpy only), `reference` the straightforward version it
must equal, `frames` the message decoding, `synthetic` ray-cast test scenes, `bench` the figures
for `grasp_cell bench`, `node` the ROS 2 node. See msgs_doc/heightmap_node.md.
"""
