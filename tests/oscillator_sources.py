"""Source text of a user's own oscillator (a unit-radius Hopf written out), for tests that write it to a .py file."""

BODY = '''
import jax.numpy as jnp, numpy as np
from typing import NamedTuple
from cpgjax.oscillators.base import Oscillator
class P(NamedTuple):
    omega: float
def init(omega=1.0): return P(float(omega))
def vf(p, s):
    r2 = s[0]**2 + s[1]**2
    return jnp.stack([-p.omega*s[1] + s[0]*(1-r2), p.omega*s[0] + s[1]*(1-r2)])
def cycle(p, ph): ph = np.asarray(ph, float); return np.stack([np.cos(ph), np.sin(ph)], -1)
def period(p): return 2*np.pi/p.omega
'''


def user_oscillator(name: str, before: str = "") -> str:
    """The oscillator's source, registered as ``name``; ``before``: lines run first when the file is loaded."""
    return f"{before}\n{BODY}OSCILLATOR = Oscillator({name!r}, init, vf, cycle, period)\n"
