"""Tools around the graph, kept out of the msg_config contract: the parameter-file and
documentation generators, echo, the MCAP recorder and the fault relay."""
