# Sampling defaults of the subgoal generator (ALGORITHM.md, "Subgoal generator"). The node that
# reads these as ROS parameters is not written yet.
generator:
  ros__parameters:
    checkpoint: "checkpoints/generator"  # a save_generator directory (config.json + model.safetensors)
    steps: 10  # DDIM steps (MEASURED.md recommends 10 on 2 CPU cores; the paper uses 50)
    text_scale: 2.5  # text guidance s_txt
    image_scale: 2.5  # image guidance s_img
    seed: 0
