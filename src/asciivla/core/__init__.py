"""The world: scenes, the ASCII raster, the action language, the simulator, the planner and teacher,
the shield. No policy, no dataset, no model; nothing here needs torch."""
