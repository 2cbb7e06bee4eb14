"""Test configuration shared by the whole suite.

The XLA CPU flag must be set before JAX initializes its backend (SPEC §9): it makes MJX 5-60x
faster on CPU. Tests run on float32 CPU with a fixed number of host devices.
"""

import os

from envs.xla import set_mjx_flag

set_mjx_flag()
