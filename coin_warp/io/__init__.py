"""Reading files safely: one restricted unpickler, checked paths, bounded npz reads."""
