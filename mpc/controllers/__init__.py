"""Speed controllers: the contract they implement (``base``), the registry from name to controller, MPC, PI and LPF."""
