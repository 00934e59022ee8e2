"""How it flies: the policy interface, batched closed-loop flights and their outcomes."""
