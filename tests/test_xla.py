"""navjax.xla: importing navjax adds its XLA options to XLA_FLAGS (the CPU backend's older fusion
emitters, which compile in half the time, and one CPU device per usable core), and a user's own
flags win."""

import os
import subprocess
import sys

from navjax import xla


DEVICES = f"--xla_force_host_platform_device_count={xla.usable_cores()}"


def test_with_defaults_appends_what_the_user_did_not_set():
    assert xla.with_defaults("") == f"--xla_cpu_use_fusion_emitters=false {DEVICES}"
    assert xla.with_defaults("  --xla_force_host_platform_device_count=7 ") == (
        "--xla_force_host_platform_device_count=7 --xla_cpu_use_fusion_emitters=false")
    # the user's value of the same flag stays, whatever it is
    assert xla.with_defaults("--xla_cpu_use_fusion_emitters=true") == f"--xla_cpu_use_fusion_emitters=true {DEVICES}"
    assert xla.with_defaults("-xla_cpu_use_fusion_emitters") == f"-xla_cpu_use_fusion_emitters {DEVICES}"
    assert xla.with_defaults("--a=1", flags=("--a=2", "--b=3")) == "--a=1 --b=3"


def test_set_defaults_and_its_off_switch():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=7"}
    xla.set_defaults(env)
    assert env["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=7", "--xla_cpu_use_fusion_emitters=false"]
    env = {}
    xla.set_defaults(env)
    assert env["XLA_FLAGS"].split() == list(xla.FLAGS)
    env = {"NAVJAX_XLA_FLAGS": "off"}
    xla.set_defaults(env)
    assert "XLA_FLAGS" not in env


_CHILD = """
import os, sys
import jax, jax.numpy as jnp
import navjax
def f(P, F):
    return jax.lax.scan(lambda P, _: (F @ P @ F.T + 0.1 * jnp.eye(19), jnp.trace(P)), P, None, length=5)
hlo = jax.jit(f).lower(jnp.eye(19), jnp.eye(19)).compile().as_text()
print(os.environ.get("XLA_FLAGS", ""), "|", len(jax.devices()), "|", hlo.count("fusion("))
"""


def _child(**env_changes):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "NAVJAX_XLA_FLAGS")}
    env.update(env_changes)
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True)
    flags, devices, fusions = out.stdout.strip().rsplit("|", 2)
    return flags.strip(), int(devices), int(fusions)


def test_the_options_reach_the_compiler():
    """In a fresh process (jax imported before navjax, no program run yet) the options are in
    XLA_FLAGS, the compiled program is the older emitters' (it fuses differently) and there is a
    CPU device per usable core; off is the compiler's default (one device)."""
    flags, devices, fusions = _child()
    off_flags, off_devices, off_fusions = _child(NAVJAX_XLA_FLAGS="off")
    explicit_flags, one, explicit_fusions = _child(XLA_FLAGS="--xla_cpu_use_fusion_emitters=false "
                                                             "--xla_force_host_platform_device_count=1")
    assert flags == " ".join(xla.FLAGS) and off_flags == ""
    assert explicit_flags == "--xla_cpu_use_fusion_emitters=false --xla_force_host_platform_device_count=1"
    assert fusions == explicit_fusions != off_fusions
    assert devices == xla.usable_cores() and off_devices == one == 1
