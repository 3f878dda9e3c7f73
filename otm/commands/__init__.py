"""The command layer: each `otm <command>` composes its settings, opens its run folder, calls the
library and writes the results there. Nothing below this floor imports it."""
