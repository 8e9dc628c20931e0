"""Starting processes: the three-node stack on one host, network namespaces, Zenoh configs."""
