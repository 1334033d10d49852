"""File formats: task files (SPEC section 3) and plan files (SPEC section 4)."""
