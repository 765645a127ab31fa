"""The robots' side: the transport protocol, its in-process implementation and the Zenoh bridge."""
