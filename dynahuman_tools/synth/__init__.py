"""The synthetic capture generator (`dyna synth`): demo data, test data, benchmarks.

    from dynahuman_tools.synth import preset, synthesize
    result = synthesize("out/demo", preset("demo", seed=3), progress=True)

An Anny subject with procedural garments and pose/velocity-dependent cloth folds performs
a blend of procedural motions in a camera dome; the capture is written in the EasyMocap
layout with exact ground truth (pose, markers, cloth, per-frame UV textures, meshes).
"""

from dynahuman_tools.synth.capture import SynthResult, synthesize
from dynahuman_tools.synth.motions import MOTIONS
from dynahuman_tools.synth.presets import PRESETS, SynthConfig, preset

__all__ = ["MOTIONS", "PRESETS", "SynthConfig", "SynthResult", "preset", "synthesize"]
