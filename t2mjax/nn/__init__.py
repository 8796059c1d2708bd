"""The networks' parts beside the design card's controller, gpt and vq: KV cache, token sampling loops, the VQ quantizers, the decoder's reach, the body evaluator."""
