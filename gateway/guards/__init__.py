"""The guard pipeline: one policy table, one runner, one Verdict type, one guard module per message kind."""
