"""The wire layer: MAVLink framing, the dialect's message table, links, the router and the tlog sink."""
