set -e
cd /work/wt/h20prior && export PYTHONPATH=$PWD
R=benchmarks/results/prior_v2
GRID=$(grep -o "GRID='.*'" /work/scratch/h20prior/final.sh | sed "s/GRID='//; s/'$//")
python benchmarks/lofo.py --val /work/scratch/h20prior/cache_val --test /work/scratch/h20prior/cache_test \
  --folds $R/folds --grid "$GRID" --val-scores $R/val_lofo_f1.json --paper-families circle --out $R/lofo_simulated
python -c "import json;d=json.load(open('$R/lofo_simulated.json'));c=d['folds']['circle']['chosen'];print('chosen', c);open('/work/scratch/h20prior/chosen.json','w').write(json.dumps(d['grid'][c]))"
SETS=$(python -c "import json;d=json.load(open('/work/scratch/h20prior/chosen.json'));print(' '.join('--set full:%s=%s' % (k, json.dumps(v)) for k, v in d.items()))")
python benchmarks/prior_study.py --cache /work/scratch/h20prior/cache_test --family dining,rows,desks,lounge,stacks --limit 120 \
  $SETS --set paper:pair_floor=0.0 --set paper:pair_floor_facing_distance=0.0 \
  --set paper:beta=0.25 --set paper:pair_neutral=0.5 --set paper:w_pair=0.25 --set paper:w_context=0.25 \
  --out $R/test_trainfamilies120_simulated
python benchmarks/prior_tables.py --lofo $R/lofo_simulated.json --study $R/test_trainfamilies120_simulated.json --out $R/test168_simulated
echo finished
