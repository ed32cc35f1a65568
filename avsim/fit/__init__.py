"""``avsim fit``: a scene preset for the user's own room, fitted from a recording of it."""
