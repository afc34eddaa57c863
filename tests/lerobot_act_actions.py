"""Run in LeRobot's own venv (never imported by the test suite): load an alohakit export with
ACTPolicy.from_pretrained and its processors, write the unnormalized action chunk of the
observation in WORK (qpos.npy, image_<cam>.npy uint8 HxWx3) to WORK/lerobot_chunk.npy.

    python lerobot_act_actions.py EXPORT_DIR WORK
"""

import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

export, work = Path(sys.argv[1]), Path(sys.argv[2])
policy = ACTPolicy.from_pretrained(str(export)).eval()
pre = PolicyProcessorPipeline.from_pretrained(str(export), config_filename="policy_preprocessor.json")
post = PolicyProcessorPipeline.from_pretrained(str(export), config_filename="policy_postprocessor.json",
                                               to_transition=policy_action_to_transition,
                                               to_output=transition_to_policy_action)
obs = {"observation.state": torch.from_numpy(np.load(work / "qpos.npy"))}
for key in policy.config.image_features:
    img = np.load(work / f"image_{key.rsplit('.', 1)[1]}.npy")
    obs[key] = torch.from_numpy(img).permute(2, 0, 1).float() / 255.0  # LeRobot's [0, 1] CHW
with torch.no_grad():
    chunk = policy.predict_action_chunk(pre(obs))  # (1, k, A) normalized
    actions = post(chunk[0])  # (k, A)
np.save(work / "lerobot_chunk.npy", actions.numpy())
