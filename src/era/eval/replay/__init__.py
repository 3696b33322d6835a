"""The self-contained 3-D replay page of a flight recording (``page``) and its vendored assets."""
