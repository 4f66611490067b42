# The Racetrack model as MoGym users have it (barto-small track), 9 actions
name: racetrack_mogym
file: racetrack_barto_sml.jani
url: https://raw.githubusercontent.com/koehlma/momba/32fa5cf6bdf6de6978f7cd8c7cd454592c38d7d0/tests/resources/racetrack/racetrack_barto_sml.jani
sha256: 463d02c22555e94f8594691435001ec7fff96e9ad6e7a7dd804769cf889b4cb2
property: goalProbability
automaton: car
gym_id: dbql/RacetrackMogym-v0
