"""The independent plan checker of SPEC section 5."""
