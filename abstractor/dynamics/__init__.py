"""Robot-agnostic tools for learned reduced-dynamics models."""
