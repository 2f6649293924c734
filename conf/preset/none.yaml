# No preset: the paper's settings as composed by the other groups.
