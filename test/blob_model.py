"""A tiny untrained Stage A model whose decoder output is bent into a sphere: meshes of a few
thousand faces (quick metrics, a surface every time) for tests of the paths around the model
(evaluation, replay). Importable from any test (``test/conftest.py`` puts this folder on
``sys.path``)."""

import torch

from physgen_ros.hand.model import HandModel
from physgen_ros.inference.pipeline import Reconstructor, ReconstructorConfig
from physgen_ros.inference.sampler_config import GuidanceConfig, SamplerConfig
from physgen_ros.models.flow import FlowTransformer
from physgen_ros.models.flow_config import flow_tiny
from physgen_ros.models.vae import StructureVAE, vae_tiny
from physgen_ros.touch.sensor_file import load_sensor_file


class BlobVAE(StructureVAE):
    """The tiny untrained VAE with its decoder output bent into a sphere (radius ½ of Ω) plus
    a small model-dependent ripple: a closed mesh of a few thousand faces instead of the
    ~10⁶-face noise of an untrained decoder, so the metrics stay quick."""

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        sdf = super().decode(z)
        u = torch.linspace(-1.0, 1.0, sdf.shape[-1], dtype=sdf.dtype)
        zz, yy, xx = torch.meshgrid(u, u, u, indexing="ij")
        return torch.sqrt(xx**2 + yy**2 + zz**2) - 0.5 + 0.02 * torch.tanh(sdf)


def blob_reconstructor(seed: int) -> Reconstructor:
    torch.manual_seed(seed)
    hand = HandModel.from_description()
    sampler = SamplerConfig(steps=2, guidance=GuidanceConfig(start_step=1))
    return Reconstructor(
        BlobVAE(vae_tiny()),
        FlowTransformer(flow_tiny()),
        hand,
        load_sensor_file(hand.description.sensors_path()),  # tactile input (bags)
        ReconstructorConfig(sampler=sampler),
        version="0.0.0-test",  # reaches every result (pose.json, the node's reply)
    )
