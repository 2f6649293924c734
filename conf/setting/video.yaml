# Natural-video distractor (paper Sec. 5.1): the background plays a video, one frame per policy
# step; a new clip and start frame per episode. The paper used Kinetics "arranging flowers" clips:
# point source_dir at a directory of them (mp4 / avi / gif). With null, a built-in stand-in: a
# moving pan/zoom view over the built-in photographs.
name: video
background:
  kind: video
  source_dir: null           # a directory of mp4/avi/gif clips; null: built-in moving photographs
  eval_source_dir: null      # evaluation clips; null: the built-in eval split (or source_dir when it is set)
