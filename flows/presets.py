"""The ψ presets' names and methods, apart from the trainer so that the CLI can read them before its
imports (``pi2vec add`` starts a network ψ's worker processes first)."""

DEFAULT_SUCCESSOR_PRESET = "lstd"
PRESET_METHODS = {"lstd": "lstd", "fast": "td", "paper": "td"}
