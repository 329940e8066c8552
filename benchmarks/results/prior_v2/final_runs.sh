set -e
cd /work/wt/h20prior && export PYTHONPATH=$PWD
R=benchmarks/results/prior_v2
GRID='{"paper": {"pair_floor": 0.0, "pair_floor_facing_distance": 0.0, "beta": 0.25, "pair_neutral": 0.5, "w_pair": 0.25, "w_context": 0.25}, "floor03": {"pair_floor": 0.3, "beta": 1.0}, "floor05": {"pair_floor": 0.5, "beta": 1.0}, "floor07": {"pair_floor": 0.7, "beta": 1.0}, "floor1": {"pair_floor": 1.0, "beta": 1.0}}'
python benchmarks/lofo.py --val /work/scratch/h20prior/cache_val --test /work/scratch/h20prior/cache_test \
  --folds $R/folds --grid "$GRID" --out $R/lofo_simulated
CH=$(python -c "import json;d=json.load(open('$R/lofo_simulated.json'));c=d['folds']['circle']['chosen'];print(c);open('/work/scratch/h20prior/chosen.json','w').write(json.dumps(d['grid'][c]))")
echo chosen $CH
SETS=$(python -c "import json;d=json.load(open('/work/scratch/h20prior/chosen.json'));print(' '.join('--set full:%s=%s' % (k, json.dumps(v)) for k, v in d.items()))")
python benchmarks/prior_study.py --cache /work/scratch/h20prior/cache_test --ref no_pairwise \
  --set no_pairwise:pairwise=false $SETS --set paper:pair_floor=0.0 --set paper:pair_floor_facing_distance=0.0 \
  --set paper:beta=0.25 --set paper:pair_neutral=0.5 --set paper:w_pair=0.25 --set paper:w_context=0.25 \
  --out $R/test300_simulated
echo finished
