"""The server benches' model flags, by the name they import them under: bench/common.py
defines them, with the other flags the benches share."""

from common import add_model_arguments, model_flags  # noqa: F401 - bench/, beside this module
