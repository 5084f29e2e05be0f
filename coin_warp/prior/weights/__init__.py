"""The shipped prior: prior.safetensors + prior.json (+ its training log).

What is here now is an interim prior trained with the ``cpu`` preset with longer budgets (23 minutes
on two CPU cores; prior.json's ``info`` says so): real weights, but small and undertrained.  Made by
``python scripts/train_prior.py --preset cpu --out DIR --threads 2 --set backbone_budget_s=840
--set control_budget_s=540 --set backbone_steps=30000 --set control_steps=30000 --set corpus_clips=600``.  The
``gpu`` preset (`python scripts/train_prior.py --preset gpu --out DIR`, about 7 minutes on
an H100) is meant to replace it; copy DIR's prior.safetensors, prior.json and train_log.json here.
"""
