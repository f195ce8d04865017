"""Production models with random weights, built from their architectures alone (no weights
exist here and none can be downloaded): the tests run the adapters' own pre- and
post-processing on the tiny ones, and bench/production_bench.py times the pipeline on the
full-size ones where a GPU is lent (the tiny ones on a CPU otherwise).

`flux_fill("full")` is FLUX.1 Fill [dev]'s published architecture (a 12 B parameter
transformer of 19 double and 38 single blocks, CLIP-L and T5-XXL text encoders, the 16-channel
VAE); `"tiny"` keeps every interface with a few thousand parameters."""

from __future__ import annotations

# The words the tiny tokenizers know: the prompts' words, the rest map to <unk>.
_WORDS = ("a an the empty pavement nothing standing there photorealistic grey stone bollard with rounded top on matching scene's light "
          "and perspective , .").split()


def _tokenizer(max_len: int, vocab: dict):
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    t = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    t.pre_tokenizer = pre_tokenizers.Whitespace()
    return PreTrainedTokenizerFast(tokenizer_object=t, pad_token="<pad>", unk_token="<unk>", bos_token="<s>", eos_token="</s>", model_max_length=max_len)


def flux_fill(size: str = "tiny", device: str = "cpu", dtype=None):
    """A FluxFillPipeline of random components: "tiny" or "full" (FLUX.1 Fill's sizes)."""
    import torch
    from diffusers import AutoencoderKL, FlowMatchEulerDiscreteScheduler, FluxFillPipeline, FluxTransformer2DModel
    from transformers import CLIPTextConfig, CLIPTextModel, T5Config, T5EncoderModel

    torch.manual_seed(0)
    words = ["<pad>", "<unk>", "<s>", "</s>"] + sorted(set(_WORDS))
    vocab = {w: i for i, w in enumerate(words)}
    dtype = dtype or torch.float32
    if size == "tiny":
        clip_cfg = CLIPTextConfig(vocab_size=len(vocab), hidden_size=32, intermediate_size=37, num_hidden_layers=1, num_attention_heads=4,
                                  max_position_embeddings=77, projection_dim=32, eos_token_id=vocab["</s>"], pad_token_id=0, bos_token_id=2)
        t5_cfg = T5Config(vocab_size=len(vocab), d_model=32, d_ff=37, d_kv=8, num_layers=1, num_heads=4, pad_token_id=0, decoder_start_token_id=0)
        vae_kw = dict(down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2, block_out_channels=(8, 16),
                      layers_per_block=1, latent_channels=4, norm_num_groups=4, shift_factor=0.0609, scaling_factor=1.5035)
        # Packed latents: 4 channels x 2 x 2 = 16; the fill input adds 16 of masked image
        # latents and 2 x 2 (the VAE's scale) x 4 of mask.
        tr_kw = dict(in_channels=48, out_channels=16, num_layers=1, num_single_layers=1, attention_head_dim=16, num_attention_heads=2,
                     joint_attention_dim=32, pooled_projection_dim=32, axes_dims_rope=[4, 4, 8])
        t5_len = 32
    elif size == "full":
        clip_cfg = CLIPTextConfig(vocab_size=49408, hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
                                  max_position_embeddings=77, projection_dim=768, eos_token_id=vocab["</s>"], pad_token_id=0, bos_token_id=2)
        t5_cfg = T5Config(vocab_size=32128, d_model=4096, d_ff=10240, d_kv=64, num_layers=24, num_heads=64, feed_forward_proj="gated-gelu",
                          pad_token_id=0, decoder_start_token_id=0)
        vae_kw = dict(down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4, block_out_channels=(128, 256, 512, 512),
                      layers_per_block=2, latent_channels=16, norm_num_groups=32, shift_factor=0.1159, scaling_factor=0.3611)
        # 16 latent channels x 2 x 2 = 64 packed; fill input 64 + 64 masked latents + 256 mask.
        tr_kw = dict(in_channels=384, out_channels=64, num_layers=19, num_single_layers=38, attention_head_dim=128, num_attention_heads=24,
                     joint_attention_dim=4096, pooled_projection_dim=768, axes_dims_rope=[16, 56, 56])
        t5_len = 512
    else:
        raise ValueError(f"size {size!r}: tiny or full")
    with torch.device(device):
        clip = CLIPTextModel(clip_cfg).to(dtype)
        t5 = T5EncoderModel(t5_cfg).to(dtype)
        vae = AutoencoderKL(in_channels=3, out_channels=3, use_quant_conv=False, use_post_quant_conv=False, **vae_kw).to(dtype)
        transformer = FluxTransformer2DModel(patch_size=1, guidance_embeds=True, **tr_kw).to(dtype)
    return FluxFillPipeline(scheduler=FlowMatchEulerDiscreteScheduler(), vae=vae, text_encoder=clip, tokenizer=_tokenizer(77, vocab),
                            text_encoder_2=t5, tokenizer_2=_tokenizer(t5_len, vocab), transformer=transformer)


def sam2_config(size: str) -> str:
    """SAM2.1's config of that size: tiny (Hiera-T) or full (Hiera-L, the largest)."""
    return {"tiny": "configs/sam2.1/sam2.1_hiera_t.yaml", "full": "configs/sam2.1/sam2.1_hiera_l.yaml"}[size]


def yolov8_config(size: str) -> str:
    """YOLOv8's architecture of that size: tiny (n) or full (x, the largest)."""
    return {"tiny": "yolov8n.yaml", "full": "yolov8x.yaml"}[size]
