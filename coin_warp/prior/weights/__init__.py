"""The shipped prior: prior.safetensors + prior.json (+ its training log).

What is here now is an interim prior trained with the ``cpu`` preset (5.7 minutes on two CPU
cores; prior.json's ``info`` says so): real weights, but small and undertrained.  The
``gpu`` preset (`python scripts/train_prior.py --preset gpu --out DIR`, about 7 minutes on
an H100) is meant to replace it; copy DIR's prior.safetensors, prior.json and train_log.json here.
"""
