"""What a run leaves on disk: run directories, checkpoints and their metadata, TensorBoard images and
the eye pictures they show."""
