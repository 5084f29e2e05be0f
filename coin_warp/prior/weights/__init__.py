"""The shipped prior: prior.safetensors + prior.json (+ its training log).

Trained on an H100 with the ``gpu`` preset (width 256, 8 blocks, ControlNet-style branch over
the first 4): ``bash scripts/gpu_train_prior.sh OUT --set backbone_budget_s=170 --set
control_budget_s=140`` (170 s backbone + 140 s control branch on 1425 procedural clips;
prior.json's ``info`` says so), weights stored as float16 and loaded as float32.  Its quality
report is in docs/prior/ (docs/prior.md has the tables).  To replace it, unpack OUT as that
script says and copy prior.safetensors, prior.json and train_log.json here.
"""
