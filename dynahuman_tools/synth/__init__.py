"""The synthetic capture generator (`dyna synth`): demo data, test data, benchmarks.

    from dynahuman_tools.synth import preset, synthesize
    result = synthesize("out/demo", preset("demo", seed=3), progress=True)

An Anny subject with procedural garments performs a blend of procedural motions in a
camera dome. Its cloth folds follow the pose, its velocity and a hidden per-sequence cloth
state (`cloth_seed`); they are shaded at texel resolution (normals and cavities of the
fold height field, `synth.wrinkles`). The capture is written in the EasyMocap layout with
exact ground truth (pose, markers, cloth and its state, per-frame UV textures with the
fold height, meshes).
"""

from dynahuman_tools.synth.capture import SynthResult, synthesize
from dynahuman_tools.synth.motions import MOTIONS
from dynahuman_tools.synth.presets import PRESETS, SynthConfig, preset

__all__ = ["MOTIONS", "PRESETS", "SynthConfig", "SynthResult", "preset", "synthesize"]
