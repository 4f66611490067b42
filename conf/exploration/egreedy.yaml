# ε-greedy: random available action with probability ε; ε ← max(end, ε·decay) per episode
defaults:
  - /schema/exploration/egreedy@_here_
  - _self_

name: egreedy
start: 1.0
end: 0.1
decay: 0.999
