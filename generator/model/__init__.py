"""Stage 1, the plant: model files (TOML) and dicts -> `Plant`, the expression grammar, the naming policy.

The names below are imported on first use, so that a light module of this package (e.g.
`model.experiment`, whose defaults the CLI's parser reads) does not load sympy."""

#: public name -> submodule that defines it
_NAMES = {
    "BUILTIN_MODEL_NAME": "loader", "builtin_model": "loader", "load_model": "loader",
    "model_from_dict": "loader",
    "DesignSpec": "plant", "Disturbance": "plant", "Output": "plant", "Plant": "plant",
    "SchedulingVariable": "plant", "TransferFunction": "plant", "Variable": "plant",
    "Wiring": "plant", "makeweight": "weights",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        import importlib
        value = getattr(importlib.import_module(f"{__name__}.{_NAMES[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
