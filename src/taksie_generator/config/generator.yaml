# Parameters of `ros2 run taksie_generator node` (defaults). Use with
#   --ros-args --params-file $(ros2 pkg prefix taksie_generator)/share/taksie_generator/config/generator.yaml
generator:
  ros__parameters:
    checkpoint: "checkpoints/generator"  # a save_generator directory (config.json + model.safetensors)
    encoder: "checkpoints/representation"  # M, as the generator was trained with
    text_encoder: ""  # CLIP directory; empty: the pretrained model's CLIP, or the packaged MiniLM
    steps: 10  # DDIM steps (the paper uses 50; see the README for the latency)
    text_scale: 1.5  # text guidance s_txt (paper: 2.5)
    image_scale: 1.5  # image guidance s_img (paper: 2.5)
    seed: 0  # subgoal i samples with a seed drawn from (seed, the episode's first frame, i)
    candidates: 1  # samples per subgoal; above 1 the medoid in M is published (K times the sampling)
    history_merge: 0.0  # M similarity at which a frame replaces the last history point (0: never, the paper's)
    eta: 0.0  # noise of each DDIM step (0: deterministic DDIM, 1: ancestral, as DDPM), drawn from the seed
    negative_prompts: true  # antonym negative prompts from the task table
    progress: true  # feed the progress history to the GRU (false: the ablation)
    image_topic: "/camera/color/image_raw"
    threads: 1  # torch CPU threads; 1 leaves a core to the policy (0: torch's default)
    sampler_nice: 19  # nice of the sampling thread: the control loop gets the cores first (0: as started)
