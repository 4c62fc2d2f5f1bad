"""Closed-loop simulation of Algorithm 1: plants, agents, channel, scenarios, plots, CLI.

Modules: :mod:`sim.plant` (true plant step), :mod:`sim.disturbances` (wind, gusts),
:mod:`sim.channel` (messages, network config), :mod:`sim.rendezvous` (theta rules, pure),
:mod:`sim.agent` (Algorithm 1 per agent), :mod:`sim.runner` (:func:`sim.runner.run_scenario`),
:mod:`sim.scenario` (TOML), :mod:`sim.results` (run files, :func:`sim.results.load_run`),
:mod:`sim.plots`, :mod:`sim.analysis`, :mod:`sim.cli`. See ``docs/simulation.md``.
"""
