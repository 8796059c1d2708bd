"""Text encoders and caption features: CLIP and MiniLM towers, their tokenizers, the cached caption features, the text table."""
