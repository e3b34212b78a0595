"""Dataset -> LoRA adapter: the Hugging Face Trainer engine, the fast CPU engine, and what they share."""
