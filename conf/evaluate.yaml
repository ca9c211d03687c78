# Replay a saved agent: python -m src.evaluate run_id=ID episodes=10 video=true
defaults:
  - evaluate_schema       # src/config/schema.py
  - mlflow: local         # mlflow.tracking_uri: the store of the job run (the evaluation run joins its experiment)
  - no_hydra_outputs
  - _self_

run_id: ???             # a job run whose agent was saved (mlflow.log_agent=true, the default for single runs)
episodes: 10            # greedy episodes (argmax_a Q(s, a), no exploration)
seed: 0                 # episode k resets the env with seed + k
video: false            # record episodes with gymnasium's RecordVideo (pip install -e '.[video]')
video_episodes: 1       # how many of the episodes to record, from the first
