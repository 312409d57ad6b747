"""Pictures of the mechanism: geometry of the deformed linkage, drawings, animation,
workspace. Presentation only: it imports the models, nothing but the experiments and
the command line imports it."""
