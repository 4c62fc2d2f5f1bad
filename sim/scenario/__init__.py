"""Scenarios: dataclasses (:mod:`.schema`), built-ins and a strict TOML format (:mod:`.toml_io`).

A scenario file::

    name = "my-case"            # optional, default the file stem
    description = "..."         # optional, one line (``ltv-mpc scenarios`` lists it)
    duration = 30.0             # simulated time limit, s (a multiple of dt)
    dt = 0.1                    # sampling period, s
    horizon = 3.0               # prediction horizon T, s (a multiple of dt)
    eta = 0.1                   # theta step, m
    epsilon = 0.1               # rendezvous (m^2) and stopping (m) tolerance
    terminal = "ellipsoid"      # "ellipsoid" | "polytope" | "none"
    solver = "osqp_ipm"         # the default; "osqp", "ipm", "clarabel", any qpsolvers name
    mode = "sequential"         # or "parallel"
    alpha_policy = "lemma2"     # "lemma2" | "capped" | "fixed"
    platform_height = 0.0       # optional: Theta's plane (the deck) above the water z = 0, m
    theta_box = [-50, 50, -50, 50]   # optional: Theta's xy box, m
    platform_size = 1.0         # optional: deck side (or [lx, ly]) of every platform, m
    landing_tolerance = 0.05    # optional: touchdown height above the platform, m
    integrator = "rk4"          # optional: "rk4" | "solve_ivp"
    substeps = 10               # optional: RK4 substeps per period
    time_budget_ms = 5.0        # optional: hard budget of each controller step, ms (see below)
    [[agent]]                   # one table per agent: landers and platforms
    kind = "quadcopter"         # "quadcopter", "boat", or "package.module:ClassName"
    name = "quad-fore"          # optional, unique; default kind + index among the kind
    land_on = "boat0"           # a lander's platform or [[pad]] (needed if there are several)
    pad = [0.5, 0.0]            # optional: a lander's pad in the platform's body frame, m
    platform_size = [2.0, 1.0]  # optional, on a platform: its deck [lx, ly], m
    position = [4.0, 2.0, 5.0]  # y_i(t0), m (a boat's z must be 0)
    velocity = [0.0, 0.0, 0.0]  # optional, m/s
    yaw = 0.0                   # optional, rad
    weight = 0.6667             # c_i of eq. 11
    Q = [30, 30, 6, 1, 1, 1, 1, 1, 1]   # optional diagonal, default the paper's
    R = [1, 1, 1, 1]                     # optional diagonal, default the paper's
    [agent.params]              # optional: fields of the vehicle's dataclass
    v_max = 12.0
    [[pad]]                     # optional, any number: a static landing pad
    name = "roof"               # optional, default pad0, pad1, ...
    position = [-1.0, -2.0, 0.5]     # deck centre, m (its z is the deck plane)
    size = [1.0, 1.0]           # optional, m (default platform_size)
    [[wind]]                    # optional, any number: constant acceleration over a window
    agent = 0
    start = 0.5
    stop = 2.0
    acceleration = [0.0, 8.0, 0.0]   # m/s^2
    [[gust]]                    # optional, any number: seeded Gauss-Markov acceleration
    agent = 0
    start = 0.0
    stop = 5.0
    std = [1.0, 1.0, 0.0]       # m/s^2
    tau = 1.0                   # s
    seed = 0
    [network]                   # optional: channel imperfections (default perfect)
    delay_steps = 0
    loss = 0.0
    duplicate = 0.0
    seed = 0
    resend = "none"             # or "ack": versions, acknowledgements, resends (sim.channel)
    resend_after = 3            # steps without every ack before a resend
    [faults]                    # optional: injected QP failures (sim.faults), per agent
    every = 5                   # one solve in 5 fails
    seed = 0                    # agent i uses seed + i
    mode = "failed"             # "failed" | "max_iterations" | "infeasible" | "non_finite"
    [landing]                   # optional: the descent guard (sim.landing)
    mode = "guarded"            # default; "direct" is the paper's (no guard)
    safe_height = 1.0           # m above the deck: hover height until rendezvous
    capture_radius = 0.3        # m: below the safe height only this close to the pad
    max_touchdown_speed = 1.0   # m/s vertical: faster is a hard landing, never landed

Scenario files are data: they are parsed by :mod:`tomllib` and nothing in them is evaluated,
except that a ``kind = "package.module:ClassName"`` imports that module (from the file's folder
first, then :data:`sys.path`), as ``python`` would. ``name`` must be a plain file name
(letters, digits, ``._-``), so that the default output folder ``runs/<name>-<time>/`` stays
under ``runs/``.

Shape: at least one agent whose vehicle has role ``"lander"``; every lander lands on a
platform agent (role ``"platform"``) or a static ``[[pad]]``, named in its ``land_on`` (which
may be left out when the scenario has exactly one of them), and every platform and pad has at
least one lander. A platform with its landers is a **group**
(:class:`~sim.scenario.schema.Group`, :attr:`Scenario.groups`): each group negotiates its own
theta by Algorithm 1 among its members (``M = 1 +`` its landers; the weights satisfy
``(1/M) sum c_i = 1`` within each group; a static pad's theta is the pad, the weights play no
part), its messages reach only its members, and groups are independent (:mod:`sim.fleet`).
Names are unique among agents and pads. Initial states must be states the vehicle can take
(its output ``y = C x``, velocity on its disturbance channels, yaw on its heading) inside its
constraints; each lander starts above its deck plane by more than ``landing_tolerance``.

``time_budget_ms`` (default none) is every agent's ``MPCOptions.time_budget_ms``: a real-time
step whose QP solves would run past it is cut (OSQP's and Clarabel's own time limit; other
backends' late results are dropped) and applies the controller's fallback, with status
``time_limit``; ``summary.json`` counts such steps in ``deadline_misses`` and ``budget_cuts``.

Limits, refused with a one-line error (constants in :mod:`sim.scenario.schema`):

=========================================  ===================================================
file                                       at most 1 MiB, UTF-8, TOML nesting within tomllib's
                                           depth; at most 64 ``[[agent]]``, 64 ``[[pad]]`` and 100
                                           ``[[wind]]`` + ``[[gust]]`` tables
``dt``                                     1e-3 to 1 s
``horizon / dt``                           an integer from 3 to 200
``duration / dt``                          an integer from 1 to 20,000 (not rounded)
``substeps``                               1 to 100
``time_budget_ms``                         (0 ms, dt]
``eta``, ``epsilon``                       (0, 10]
``platform_height``                        0 to 100 m
``platform_size``, ``size``                (0, 20] m each side
``pad`` (a lander's)                       magnitude at most 20 m per component
static pad height                          0 to 100 m
``landing_tolerance``                      (0, 1] m and below the lander's start height
positions, ``theta_box``                   magnitude at most 10 km per component
``yaw``                                    [-2 pi, 2 pi] rad
``Q``, ``R`` entries                       1e-3 to 1e3, largest / smallest at most 1e4
wind acceleration, gust std                norm at most 20 m/s^2 (about 2 g)
gust windows                               3600 s in all; ``tau`` in (0, 1e4] s
``faults.every``, ``network.delay_steps``  at most 1,000,000 (``resend_after`` too)
seeds, integers                            64-bit (TOML)
``[agent.params]`` numbers                 magnitude at most 1e6, then the vehicle's checks
=========================================  ===================================================

Unknown keys and wrong values raise :class:`ltv_mpc.ConfigError` with a one-line message that
starts with the file, names the key path and quotes at most 40 characters of the value
(``nominal.toml: agent[1].kind: got 'car', expected one of boat, quadcopter or
'package.module:ClassName'``).
"""

from sim.scenario.schema import (
    DEFAULT_Q,
    DEFAULT_R,
    MODES,
    PAPER_WEIGHTS,
    TERMINALS,
    AgentSpec,
    Group,
    GustSpec,
    PadSpec,
    Scenario,
    WindSpec,
    initial_state,
)
from sim.scenario.toml_io import (
    builtin,
    builtin_names,
    dumps,
    load_scenario,
    loads,
    read_scenario_text,
    scenario_from_dict,
)

__all__ = [
    "DEFAULT_Q",
    "DEFAULT_R",
    "MODES",
    "PAPER_WEIGHTS",
    "TERMINALS",
    "AgentSpec",
    "Group",
    "GustSpec",
    "PadSpec",
    "Scenario",
    "WindSpec",
    "builtin",
    "builtin_names",
    "dumps",
    "initial_state",
    "load_scenario",
    "loads",
    "read_scenario_text",
    "scenario_from_dict",
]
