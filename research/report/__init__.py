"""Publishing: the results pages' generated sections, their verdicts and the figures, from the data files alone."""
