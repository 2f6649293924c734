# Image distractor (paper Sec. 5.1): skybox and floor pixels replaced by a natural image, a new one
# per episode. Exact: only background pixels (segmentation: skybox + plane geoms) change.
name: image
background:
  kind: image
  source_dir: null           # a directory of png/jpg images; null: built-in photographs (scikit-image / scikit-learn)
  eval_source_dir: null      # evaluation images; null: the built-in eval split (or source_dir when it is set)
