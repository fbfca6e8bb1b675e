"""train.py's JAX settings: set when unset, never over what the user chose."""

from adasac_jax import runtime


def test_defaults_fill_only_unset_variables():
    environ = {"XLA_PYTHON_CLIENT_PREALLOCATE": "true", "XLA_FLAGS": "--xla_dump_to=/tmp/x"}
    applied = runtime.apply_defaults(environ)
    assert environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "true"  # the user's value stays
    assert environ["JAX_DEFAULT_MATMUL_PRECISION"] == "highest"
    assert environ["XLA_FLAGS"] == "--xla_dump_to=/tmp/x --xla_gpu_triton_gemm_any=True"
    assert set(applied) == {"JAX_DEFAULT_MATMUL_PRECISION", "XLA_FLAGS"}


def test_a_flag_the_user_set_is_not_repeated():
    environ = {
        "XLA_FLAGS": "--xla_gpu_triton_gemm_any=false",
        "JAX_DEFAULT_MATMUL_PRECISION": "default",
    }
    runtime.apply_defaults(environ)
    assert environ["XLA_FLAGS"] == "--xla_gpu_triton_gemm_any=false"
    assert environ["JAX_DEFAULT_MATMUL_PRECISION"] == "default"
    assert environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
    assert runtime.apply_defaults(environ) == {}  # a second call changes nothing
