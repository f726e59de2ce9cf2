"""Parametric body models behind one interface: Anny (default) and SMPL-X.

body = load_body_model("anny")
out = body(pose[B, J, 3], shape[B, S], transl[B, 3])   # BodyOutput
kp = body.markers("coco17_feet", out)                  # [B, 23, 3]
"""

from .markers import COCO17, COCO17_FEET
from .model import BodyModel, BodyOutput
from .registry import BODY_MODELS, load_body_model

__all__ = ["BODY_MODELS", "COCO17", "COCO17_FEET", "BodyModel", "BodyOutput", "load_body_model"]
