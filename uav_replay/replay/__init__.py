"""Files and time: MCAP reading (mcap_io, source, decode, recover, prefetch), writing (writer),
the stamps of every message (stamp_index), the common clock (clock), sync, player and check."""
