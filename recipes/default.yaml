# The default recipe: params.yaml as committed, no overrides (the main job's own settings;
# `python scripts/studies.py run --recipe default --parts precision`).
{}
