"""asciivla: ASCII art turns text-only LLMs into vision-language-action controllers."""

__version__ = "0.1.0"
