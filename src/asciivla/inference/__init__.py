"""Running models: the machine's capability (dtype and decoder), model and tokenizer loading, and
the decoders (Hugging Face greedy, the lean CPU decoder, llama.cpp, drafts, DSL-constrained)."""
