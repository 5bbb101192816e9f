"""Post-hoc interpretation: saliency, the latent-decision decoder, RSM and figures."""
