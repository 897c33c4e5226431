"""Files and time: MCAP source and writer, common clock, sync, player, check, simulate."""
