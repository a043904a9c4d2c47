"""TaKSIE's progress evaluator."""
