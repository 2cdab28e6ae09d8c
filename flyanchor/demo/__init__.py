"""Core-library demonstration: the paper's numeric chain closed-loop in an analytic world."""
