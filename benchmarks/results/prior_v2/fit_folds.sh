# The fold priors of folds/: every training family but F (dining was fitted first, by hand, with the same command)
cd "$(git rev-parse --show-toplevel)" && export PYTHONPATH=$PWD
ALL="dining rows desks lounge stacks"
for f in dining rows desks lounge stacks; do
  fams=$(echo $ALL | tr ' ' '\n' | grep -vx $f | paste -sd,)
  python -m seethrough_pgm.cli fit-prior --scenes 4000 --seed 0 --families $fams --heldout 1000 \
    --out benchmarks/results/prior_v2/folds/chair-chair.no-$f.json --report benchmarks/results/prior_v2/folds/chair-chair.no-$f.report.json
done
