# policy group: a trained actor from a file (deepsea_rl/policies.py). The file comes from the
# top-level `checkpoint=PATH` (a deepsea_rl checkpoint, an exported actor, or a run dir).
name: checkpoint
path: ${checkpoint}
allow_unsafe: ${oc.select:allow_unsafe,false}  # top-level allow_unsafe=true (UNSAFE opt-in)
