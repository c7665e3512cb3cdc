"""Built-in dynamics models: the causal transformer (NRD) and a windowed MLP baseline."""

from plugins.models import mlp, transformer  # noqa: F401
