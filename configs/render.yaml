# rerank-render: render recorded episodes of a dataset by replaying their recorded joint commands
# (no policy needed), each as MP4, GIF and a frame strip, the executed chunk drawn at each decision.
#   rerank-render dataset=data/lift_scripted 'episodes=[0,1,2]'
defaults:
  - render_schema
  - _self_

dataset: ???             # a folder written by rerank-collect
episodes: [0]            # episode ids
out: null                # default: <dataset>/videos
video:
  width: 256             # pixels per camera frame
  height: 256
  stride: 2              # render every stride-th control step
  cameras: [top, overview]
  fps: 15
  gif: true
  gif_scale: 0.5
  shadows: false
  traces: true

hydra:
  run:
    dir: outputs/render/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
