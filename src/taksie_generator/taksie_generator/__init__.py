"""TaKSIE subgoal generator: InstructPix2Pix-style diffusion conditioned on text and task progress."""
