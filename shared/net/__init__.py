"""Network edges shared by the agent, the SITL and the ground station."""
