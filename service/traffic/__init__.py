"""Traffic: the live schedule's admission, planning around the standing carts, standing references."""
