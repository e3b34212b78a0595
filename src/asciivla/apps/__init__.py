"""Commands that join the layers: DAgger, the demo, play, serving, token statistics, scene tools."""
