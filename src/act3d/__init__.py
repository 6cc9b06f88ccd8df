"""act3d: Act3D (3D feature field transformers) for language-conditioned 6-DoF manipulation."""

__version__ = "0.1.0"
