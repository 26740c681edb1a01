"""numpy or jax: the array module a geometric helper of this package computes with."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def array_module(*arrays):
    """``jax.numpy`` if any of ``arrays`` is a jax.Array (traced values included), else ``numpy``:
    the views' geometry returns numpy for numpy inputs and jax for jax inputs."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np
