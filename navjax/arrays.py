"""NumPy or jax.numpy, by what a function is given.

Host-side set-up (the start-up's alignment, the parameters' noise and priors, the levers) is
called both eagerly, on plain numbers, and inside jit, grad and vmap, on traced values.  Eagerly,
every jax.numpy call is a small XLA program compiled, or loaded from the persistent cache, one by
one (about 10 ms each on a 2-core CPU); with NumPy it is plain arithmetic.  :func:`array_module`
picks the module from the inputs, so one function body serves both.
"""

import jax.numpy as jnp
import numpy as np

_HOST = (np.ndarray, np.generic, float, int, bool)


def array_module(*xs):
    """``numpy`` when every ``x`` is host data (NumPy arrays and scalars, Python numbers);
    ``jax.numpy`` otherwise (a traced value, or an array already on a device)."""
    return np if all(isinstance(x, _HOST) for x in xs) else jnp
