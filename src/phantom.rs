//! Synthetic phantoms with analytic truth. STUB — to be implemented.
