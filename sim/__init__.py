"""Closed-loop simulation of Algorithm 1: plants, agents, channel, scenarios, plots, CLI."""
