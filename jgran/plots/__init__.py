"""Pictures: the run figure, the regime maps, movies."""
