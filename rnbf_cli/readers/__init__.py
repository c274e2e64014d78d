"""Source readers: each turns one recording format into a sequence of posed RGB-D frames."""
