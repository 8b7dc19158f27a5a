"""The ground side: config composition, stages, run directories, CLI, downlink decoding."""
