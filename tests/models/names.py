"""The network variants the model tests build (``small_model(name)`` in ``conftest.py``)."""

MODELS = (
    "prednet",
    "double_prong",
    "predrnnpp",
    "predrnnpp_paper",
    "mim",
    "mim_paper",
    "simvp",
    "tau",
)
