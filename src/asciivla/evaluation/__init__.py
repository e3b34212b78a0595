"""Policy -> metrics and pictures: the metric suite and its tables, paired comparisons, the terminal
view, replays and the HTML report."""
