"""Stage 1, the plant: model files (TOML) and dicts -> `Plant`, the expression grammar, the naming policy."""

from .loader import BUILTIN_MODEL_NAME, builtin_model, load_model, model_from_dict
from .plant import (
           DesignSpec,
           Disturbance,
           Output,
           Plant,
           SchedulingVariable,
           TransferFunction,
           Variable,
           Wiring,
)

__all__ = ["BUILTIN_MODEL_NAME", "DesignSpec", "Disturbance", "Output", "Plant", "SchedulingVariable",
           "TransferFunction", "Variable", "Wiring", "builtin_model", "load_model", "model_from_dict"]
