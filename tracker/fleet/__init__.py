"""Several trackers sharing one fleet: claims, membership, hot standby, and the fleet's ownership policy
and node."""
