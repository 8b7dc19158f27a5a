"""The digital twin: physics, macro-action flight software, and Gymnasium envs."""
