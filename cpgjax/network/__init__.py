"""CPG networks: learned CPGs coupled in phase, with gaits, online modulation and feedback.

    net = network.couple([fr, fl, rr, rl], "walk", names=network.LEGS)   # fitted Models, any dimensions
    state = network.init(net.params)
    state, trace = network.run(net.params, state, 400, net.period / 200)  # trace.q, trace.theta
    params = network.with_gait(net.params, "trot")                         # moves there smoothly
    params = network.modulate(params, omega=2 * params.omega, amplitude=1.2)
    params = network.entrain(params)                                       # then pass signal= to run/step,
    state = network.listen(params, state, first_sample)                    #   the estimator primed
    state = network.reset_phase(params, state, unit=0, theta=0.0)          # an event
    state = network.hold(params, state, measured)                          # a hand holds a limb
    report = network.switch_report(old_model, new_model)                   # safe to switch behaviour?
    network.save("net.npz", net); net = network.load("net.npz")

Modules: ``units`` (a unit's phase and speed tables), ``dynamics`` (params, state, field, step,
rollout), ``gaits`` (presets, bias matrices), ``build`` (couple, init, setters), ``feedback``
(entrainment, reset, hold), ``behaviour`` (switching), ``analysis`` (simulate, sweep, check),
``measure`` (figures from traces), ``io`` (the network file), ``legs`` (the Laikago leg CPGs),
``scenarios`` (the experiments), ``cli`` (``cpgjax couple``). The equations are in
``dynamics``'s docstring; docs/networks.md gives the design and the measured figures.
"""
from cpgjax.network.analysis import check, locked_cycle, run, start, simulate, sweep
from cpgjax.network.behaviour import switch, switch_report
from cpgjax.network.build import Network, couple, init, modulate, with_gait
from cpgjax.network.dynamics import (Entrain, Filter, NetParams, NetState, Sense, Trace, coupled_field, output,
                                     phases, rollout, state_rate, steady_field, step)
from cpgjax.network.feedback import entrain, hand_rollout, held, hold, listen, reset_phase, signal_phase
from cpgjax.network.gaits import LAGS, LEGS
from cpgjax.network.io import load, save
from cpgjax.network.units import Unit, make_unit

__all__ = ["Network", "NetParams", "NetState", "Entrain", "Filter", "Sense", "Trace", "Unit", "couple", "init", "step",
           "rollout", "run", "output", "phases", "coupled_field", "state_rate", "steady_field", "with_gait", "modulate",
           "entrain", "listen", "reset_phase", "hold", "held", "hand_rollout", "signal_phase", "switch",
           "switch_report", "simulate", "sweep", "check", "locked_cycle", "start", "save", "load", "make_unit", "LAGS",
           "LEGS"]
