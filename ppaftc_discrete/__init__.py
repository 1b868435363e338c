"""ppaftc_discrete: the float64 reference of the discrete-time PPAFTC controller.

Modules, from the bottom up:

* ``funnel``     the prescribed-performance functions mu(t) of the paper
* ``reference``  the trajectory y_d(t)
* ``plant``      the DC motor, dead zone, actuator faults and disturbances
* ``controller`` the observer + adaptive backstepping law as init/step
* ``simulate``   the sampled-data loop (zero-order hold, RK4 plant)
* ``continuous`` the same law in continuous time, integrated by solve_ivp
* ``scenario``   TOML scenario files, including the paper's seven cases
* ``metrics``, ``runner``, ``plotting``, ``figures``, ``cli``
"""
from .controller import ControllerConfig, ControllerState, controller_init, controller_step
from .errors import ParameterError, ScenarioError
from .funnel import FunnelConfig, funnel

__all__ = ["ControllerConfig", "ControllerState", "controller_init", "controller_step",
           "FunnelConfig", "funnel", "ParameterError", "ScenarioError"]
