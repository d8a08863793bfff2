"""The simulated world: plants (:mod:`sim.physics.plant`, the identified autopilot response
:mod:`~sim.physics.autopilot_model`), the air (:mod:`~sim.physics.wind`,
:mod:`~sim.physics.turbulence`, :mod:`~sim.physics.gusts`, :mod:`~sim.physics.downwash`) and
the sensors (:mod:`~sim.physics.sensors`)."""
