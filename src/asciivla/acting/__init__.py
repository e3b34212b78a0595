"""Acting: what a policy sees (prompts, the observation builder), the batched Policy interface with
the teacher and random policies, and lockstep episodes."""
