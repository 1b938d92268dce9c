"""msg_config: the one place for topic names, message types, QoS, parameter tables and files."""
