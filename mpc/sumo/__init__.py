"""SUMO: its native CC vehicle on the bundled road, and co-simulation of a speedmpc vehicle among SUMO traffic."""
