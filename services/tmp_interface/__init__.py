"""The TMP Interface: from symbolic actions to planned, executed motions."""
