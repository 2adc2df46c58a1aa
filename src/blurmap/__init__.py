"""blurmap: which blur affects each part of a photograph."""
