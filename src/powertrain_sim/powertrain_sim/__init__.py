"""Simulated automotive powertrain with backlash (Lagerberg 2004, Nordin et al. 1997).

ROS-free core: vehicle files (:mod:`.vehicle`), the piecewise-linear plant
(:mod:`.model`, :mod:`.plant`), tooth-wheel sensors and the ECS signal
(:mod:`.sensors`), road load, scenarios, metrics and data sets. The ROS 2
nodes live in :mod:`.nodes`.
"""
