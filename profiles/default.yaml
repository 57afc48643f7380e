# The default profile: params.yaml as committed, no overrides (the main job's own settings;
# scripts/ablation.py --profile default --parts precision).
{}
