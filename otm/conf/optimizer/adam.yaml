# otm's recipe (otm.settings.OptimizerSettings): the paper's Adam with the learning rate decayed on a
# cosine to 1e-5, phi batch 1024, 8000 outer iterations (docs/recipe.md has the measurements).
name: adam
