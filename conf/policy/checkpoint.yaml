# policy group: a trained actor from a file (deepsea_rl/policies.py). The file comes from the
# top-level `checkpoint=PATH` (a deepsea_rl checkpoint, an exported actor, or a run dir).
name: checkpoint
path: ${checkpoint}
