"""envs/xla.py: the MJX flag goes on for the physics processes and off for training (SPEC §9)."""

from envs.xla import MJX_CPU_FLAG, with_mjx_flag, without_mjx_flag


def test_mjx_flag_round_trip_keeps_other_flags():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2", "HOME": "/h"}
    on = with_mjx_flag(env)
    assert on["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=2", MJX_CPU_FLAG]
    assert without_mjx_flag(on) == env
    assert env["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"  # inputs not mutated


def test_explicit_user_setting_is_left_as_written():
    env = {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}
    assert with_mjx_flag(env) == env
    assert without_mjx_flag(env) == env
    assert with_mjx_flag({})["XLA_FLAGS"] == MJX_CPU_FLAG
