"""The shipped prior: prior.safetensors + prior.json (+ training log and loss curves), trained on a GPU."""
