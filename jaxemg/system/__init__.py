"""The whole system in simulation (issue 32): the trained parts joined in the mobile-manipulation
scenes of :mod:`jaxemg.sim.mobile_scene`.

- :mod:`jaxemg.system.posture_driver` -- an exported posture policy (or the paper's rule switch)
  holding the free base of a mobile scene at its control rate while the arm moves.
"""
