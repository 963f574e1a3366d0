"""The live explorer: `dcgame explore` serves a local web page over the engine (issue 12)."""
