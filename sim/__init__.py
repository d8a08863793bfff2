"""The simulator: the simulated world (:mod:`sim.physics`), the fast rehearsal and its
scoring (:mod:`sim.rehearsal`), the MAVLink SITL (:mod:`sim.sitl`) and the full-stack
rehearsal that flies GCS, broker, SITL and agents together (:mod:`sim.fullstack`)."""
