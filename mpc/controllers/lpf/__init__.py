"""The first-order-lag cruise control of SUMO/Plexe (and the thesis's variant), costed on the vehicle."""
